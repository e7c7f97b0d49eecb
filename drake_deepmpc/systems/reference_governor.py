"""The reference governor: Algorithm 2, eq. (8), on tightened constraints."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from drake_deepmpc.numerics import all_finite
from drake_deepmpc.optimization import make_trajectory_program
from drake_deepmpc.optimization.backends import Sqp, shorthand
from drake_deepmpc.systems.context_scratch import declare_program_scratch
from drake_deepmpc.systems.state_input import eval_state
from drake_deepmpc.systems.tracking_mpc import reduced_input_bounds
from drake_deepmpc.validation import box_text

#: The largest defect |x_{i+1} − f̄(x_i, u_i)| an SQP plan may keep (its last
#: QP holds the dynamics linearized about the previous iterate, exact to
#: about the square of the last step).
_PLAN_DEFECT_TOLERANCE = 1e-6

#: The ``governor_diagnostics`` output port (and the governor's bookkeeping):
#: the sample ``step`` t, the step ``plan_start`` at which the current plan
#: starts (0, or that of the last re-plan), ``failed_replans`` (re-plans that
#: found no trajectory: the old plan was kept), ``plan_cost`` (eq. 8) and
#: ``fallback_plans`` (plans, the initial one included, that the fallback NLP
#: solver found after the exact SQP did not converge).
GovernorDiagnostics = namedview(
    "GovernorDiagnostics",
    [
        "step",
        "plan_start",
        "failed_replans",
        "plan_cost",
        "fallback_plans",
        "refused_targets",
    ],
)


class InfeasibleReferenceError(RuntimeError):
    """Eq. (8) has no solution; the message says which set to relax."""


@dataclass
class ReferencePlan:
    """A reference trajectory (x^r_i, u^r_i), i = 0..N_ref.

    ``inputs[N_ref]`` is the set-point input u^s, so that holding the final
    row past the end holds the equilibrium (x^s, u^s).
    """

    states: np.ndarray  # (N_ref+1, n)
    inputs: np.ndarray  # (N_ref+1, m)
    cost: float  # eq. (8) as written: Σ_{i<N} ||x_i − x^s||²_Q + ||u_i − u^s||²_R
    # The solver that found it (a backend's shorthand), the fallback's after
    # a failed SQP (None: read back from a Context, which keeps only the
    # count).
    solver: str | None = None


def tightened_sets(model, config):
    """(x_lower, x_upper, (u_lower, u_upper)) of X_r and U_r (§4 heuristic).

    X_r = c + tightening·(X − c) shrinks the box X about the centre c of
    ``governor.tightening_center``: the origin (the paper's X_r = 0.9 X), the
    centre of X or the set-point x^s. U_r = c_u + tightening·(Ū − c_u)
    shrinks Ū = [input_lower + u^a_max, input_upper − u^a_max] by the same
    factor about its own centre c_u, per component: for the paper's
    symmetric U that centre is 0, so U_r = tightening·Ū.

    Raises:
        ValueError: if the ``governor`` section is invalid.
    """
    gov = config.governor
    gov.validate()
    factor = gov.tightening
    lower, upper = model.state_lower, model.state_upper
    center = {
        "origin": np.zeros_like(lower),
        "box_center": (lower + upper) / 2,
        "setpoint": model.state_setpoint,
    }[gov.tightening_center]
    # About Ū's centre, not the origin or u^s: a one-sided Ū (a thrust in
    # [0, u_upper]) need not contain the origin, and scaling about u^s would
    # move the symmetric paper box's U_r wherever u^s ≠ 0; the centre keeps
    # every component's margin a fixed share of its range.
    u_lower, u_upper = reduced_input_bounds(model, config.learning_authority)
    u_center = (u_lower + u_upper) / 2
    return (
        center + factor * (lower - center),
        center + factor * (upper - center),
        (
            u_center + factor * (u_lower - u_center),
            u_center + factor * (u_upper - u_center),
        ),
    )


def check_tightened_sets(model, config):
    """ValueError unless the tightening shrinks X (about the origin, X must
    contain it), the set-point lies in X_r and its input u^s in U_r."""
    outside = np.any(model.state_lower > 0) or np.any(model.state_upper < 0)
    if config.governor.tightening_center == "origin" and outside:
        raise ValueError(
            "governor.tightening_center='origin' scales the box X about the "
            f"origin, so X must contain it: state_lower={model.state_lower}, "
            f"state_upper={model.state_upper}; allowed: X containing the origin, "
            "or governor.tightening_center 'box_center' or 'setpoint'"
        )
    lo, hi, (u_lo, u_hi) = tightened_sets(model, config)
    xs = model.state_setpoint
    if np.any(xs < lo) or np.any(xs > hi):
        raise ValueError(
            f"state_setpoint={xs.tolist()} lies outside the tightened "
            f"X_r=[{lo.tolist()}, {hi.tolist()}]; allowed: inside X_r (raise "
            "governor.tightening towards 1)"
        )
    us = model.input_setpoint
    if np.any(us < u_lo) or np.any(us > u_hi):
        raise ValueError(
            f"input_setpoint u^s={np.round(us, 6).tolist()} lies outside the "
            f"tightened U_r={box_text(u_lo, u_hi)}; allowed: inside U_r, which "
            "holding x^s needs (raise governor.tightening towards 1, lower "
            "learning_authority, or widen input_lower/input_upper)"
        )


class ReferenceGovernor(LeafSystem):
    """Plans (x^r, u^r) once by Algorithm 2 and outputs its preview each step.

    .. pydrake_system::

        name: ReferenceGovernor
        input_ports:
        - state
        - target (optional)
        output_ports:
        - state_reference
        - input_reference
        - governor_diagnostics

    At initialization it reads ``state`` (the plant's x_0) and solves eq. (8):
    min Σ_{i<N} ||x_i − x^s||²_Q + ||u_i − u^s||²_R over the nominal dynamics
    f̄, with x_0 given, x_N = x^s, x_{i+1} ∈ X_r and u_i ∈ U_r, by
    ``governor.solver`` (the default: the exact-Hessian SQP, with SNOPT
    where it does not converge; see :meth:`plan`). When the
    optional ``target`` input (a new x^s) changes, it re-plans from the next
    reference point (the paper's tracking case). ``state`` and ``target``
    have no direct feedthrough: the outputs depend only on the plan and the
    step counter in the discrete state.

    ``state_reference`` stacks x^r_{t..t+N} ((N+1)·n) and ``input_reference``
    stacks u^r_{t..t+N−1} (N·m), holding the final point past the plan's end;
    ``governor_diagnostics`` is a :data:`GovernorDiagnostics` [step,
    plan_start, failed_replans, plan_cost, fallback_plans, refused_targets]:
    a ``target`` that is not finite is refused each sample it is on the port
    (counted in ``refused_targets``; the plan is kept), and at
    initialization is a ``ValueError``. Each Context has
    its own programs for re-plans (the solver's and, for the SQP, the
    fallback's), built at initialization when ``target`` is connected.

    Args:
        model: The :class:`ControlAffineModel` (its f̄, X, U, x^s, u^s).
        config: A :class:`ControllerConfig` (governor horizon and tightening,
            the MPC's Q and R, and u^a_max for Ū).
        default_plan: The plan from x_0 to x^s if the caller has it (another
            controller's governor on the same model and config:
            :attr:`default_plan`); solved at construction otherwise.
    """

    def __init__(self, model, config, default_plan: ReferencePlan = None):
        super().__init__()
        check_tightened_sets(model, config)
        self.model = model
        self.preview_horizon = N = config.mpc.horizon
        self._Q = np.diag(config.mpc.state_weights)
        self._R = np.diag(config.mpc.input_weights)
        self._governor_config = config.governor
        self._backend = config.governor.backend()
        self._sets = tightened_sets(model, config)
        self._program = declare_program_scratch(self, self.make_program)
        self._fallback_program = declare_program_scratch(
            self, lambda: self.make_program(self._governor_config.fallback)
        )

        n, m = model.num_states, model.num_inputs
        self._default_plan = self._checked_default_plan(default_plan)
        self._plan_states = self.DeclareDiscreteState(
            BasicVector(self._default_plan.states.ravel())
        )
        self._plan_inputs = self.DeclareDiscreteState(
            BasicVector(self._default_plan.inputs.ravel())
        )
        self._book = self.DeclareDiscreteState(
            BasicVector(self._initial_book(self._default_plan)[:])
        )
        self._target = self.DeclareDiscreteState(BasicVector(model.state_setpoint))
        self._state_port = self.DeclareVectorInputPort("state", n)
        self._target_port = self.DeclareVectorInputPort("target", n)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(model.time_step, 0.0, self._advance)
        deps = {self.xd_ticket()}
        self.DeclareVectorOutputPort(
            "state_reference",
            (N + 1) * n,
            self._calc_states,
            prerequisites_of_calc=deps,
        )
        self.DeclareVectorOutputPort(
            "input_reference", N * m, self._calc_inputs, prerequisites_of_calc=deps
        )
        self.DeclareVectorOutputPort(
            "governor_diagnostics",
            len(GovernorDiagnostics.get_fields()),
            lambda c, out: out.SetFromVector(self._book_value(c)[:]),
            prerequisites_of_calc=deps,
        )

    @property
    def default_plan(self) -> ReferencePlan:
        """The plan from the model's x_0 to x^s, which a Context starting
        there follows without solving eq. (8) again."""
        return self._default_plan

    def _checked_default_plan(self, plan):
        model = self.model
        if plan is None:
            return self.plan(model.initial_state, model.state_setpoint)
        shape = (self._governor_config.horizon + 1, model.num_states)
        if (
            plan.states.shape != shape
            or not np.array_equal(plan.states[0], model.initial_state)
            or not np.allclose(plan.states[-1], model.state_setpoint, atol=1e-8)
        ):
            raise ValueError(
                f"default_plan has states of shape {plan.states.shape} from "
                f"{plan.states[0].tolist()}; allowed: {shape}, from x_0="
                f"{model.initial_state.tolist()} to x^s={model.state_setpoint.tolist()}"
            )
        return plan

    def make_program(self, backend=None):
        """A new program of eq. (8) on X_r and U_r (x_0 and x_N set per plan)
        for ``backend`` (None: ``governor.solver``'s)."""
        gov = self._governor_config
        n = self.model.num_states
        # Its own model, as for the MPC's program: one per Context.
        program = make_trajectory_program(
            self.model.with_own_scratch(),
            gov.horizon,
            self._Q,
            self._R,
            np.zeros((n, n)),
            backend or self._backend,
        )
        lo, hi, u_bounds = self._sets
        for i in range(1, gov.horizon):
            program.set_state_bounds(i, lo, hi)
        for i in range(gov.horizon):
            program.set_input_bounds(i, *u_bounds)
        return program

    def plan(self, x0, target, program=None, fallback_program=None) -> ReferencePlan:
        """Algorithm 2 from ``x0`` to the set-point ``target``. With
        ``governor.solver: sqp``, a plan on which the SQP does not converge
        is solved again by ``governor.fallback`` (the plan's ``solver``
        says so, and ``governor_diagnostics`` counts it).

        Args:
            program: The program to solve (from :meth:`make_program`); a new
                one when None.
            fallback_program: The ``governor.fallback`` program (from
                ``make_program(governor.fallback)``); a new one when None.

        Raises:
            InfeasibleReferenceError: if ``x0`` lies outside X, the target's
                u^s outside U_r, or eq. (8) has no solution.
        """
        x0 = np.asarray(x0, dtype=float)
        self._check_inside_x(x0)
        xs = np.asarray(target, dtype=float)
        sqp = isinstance(self._backend, Sqp)
        solver = shorthand(self._backend)
        program = program or self.make_program()
        us = program.model.equilibrium_input(xs)
        self._check_setpoint_input(xs, us)
        try:
            solution = self._solve(program, x0, xs, us)
        except (RuntimeError, ValueError):
            if not sqp:
                raise
            solution = None  # the SQP raised: the fallback plans
        if sqp:
            if solution is not None and self._converged(program.model, solution):
                # x_0 and x_N exactly x_0 and x^s, every knot in X_r and U_r.
                solution = program.clip_to_bounds(solution)
            else:
                fallback = self._governor_config.fallback
                solver = shorthand(fallback)
                fallback_program = fallback_program or self.make_program(fallback)
                solution = self._solve(fallback_program, x0, xs, us)
        N = program.horizon
        if not solution.success:
            lo, hi, (u_lo, u_hi) = self._sets
            raise InfeasibleReferenceError(
                f"the reference governor (eq. 8) found no trajectory from "
                f"x0={np.round(x0, 4).tolist()} to x^s={xs.tolist()} in {N} steps "
                f"({solution.status.name.removeprefix('k')}, {solver}) within "
                f"X_r=[{np.round(lo, 4).tolist()}, {np.round(hi, 4).tolist()}] and "
                f"U_r={box_text(u_lo, u_hi)}. "
                "Relax X_r/U_r (governor.tightening closer to 1), leave the MPC more "
                "authority (lower learning_authority, which enlarges Ū ⊃ U_r), "
                "or lengthen governor.horizon."
            )
        inputs = np.vstack([solution.inputs, us])
        dx = solution.states[:N] - xs
        du = solution.inputs - us
        cost = float(
            np.einsum("ij,jk,ik->", dx, self._Q, dx)
            + np.einsum("ij,jk,ik->", du, self._R, du)
        )
        return ReferencePlan(solution.states, inputs, cost, solver)

    @staticmethod
    def _solve(program, x0, xs, us):
        """Eq. (8) from x_0 to x^s on ``program``, from the straight line."""
        N = program.horizon
        program.set_state_bounds(0, x0, x0)
        program.set_state_bounds(N, xs, xs)
        program.set_reference(np.tile(xs, (N + 1, 1)), np.tile(us, (N, 1)))
        return program.solve(np.linspace(x0, xs, N + 1), np.tile(us, (N, 1)))

    @staticmethod
    def _converged(model, solution):
        """The SQP stopped on its tolerance on a plan that keeps f̄."""
        X, U = solution.states, solution.inputs
        defect = X[1:] - model.nominal_dynamics_batch(X[:-1], U)
        return solution.converged and bool(
            np.all(np.abs(defect) <= _PLAN_DEFECT_TOLERANCE)
        )

    def _check_setpoint_input(self, xs, us):
        # The plan ends holding (x^s, u^s), which U_r must allow.
        _, _, (u_lo, u_hi) = self._sets
        if np.any(us < u_lo) or np.any(us > u_hi):
            raise InfeasibleReferenceError(
                f"the target x^s={xs.tolist()} needs u^s={np.round(us, 6).tolist()}, "
                f"outside U_r={box_text(u_lo, u_hi)}; allowed: a target held "
                "by an input inside U_r (or relax U_r: governor.tightening "
                "closer to 1, lower learning_authority)"
            )

    def _check_inside_x(self, x0):
        # Outside X eq. (8) is infeasible whatever X_r, U_r and N, so say
        # where x_0 is rather than which set to relax.
        model = self.model
        lo, hi = model.state_lower, model.state_upper
        outside = np.flatnonzero(~((x0 >= lo) & (x0 <= hi)))
        if outside.size:
            coordinates = ", ".join(
                f"x_0[{i}] ({model.state_names[i]}) = {x0[i]:g} not in "
                f"[{lo[i]:g}, {hi[i]:g}]"
                for i in outside
            )
            raise InfeasibleReferenceError(
                f"the initial state x_0={x0.tolist()} lies outside X ({coordinates}"
                f"); allowed: inside X=[{lo.tolist()}, {hi.tolist()}]. At "
                "initialization the governor plans from the measured x_0 (the "
                "plant's state): set it inside X."
            )

    def _initial_book(self, plan):
        book = GovernorDiagnostics(np.zeros(len(GovernorDiagnostics.get_fields())))
        book.plan_cost = plan.cost
        book.fallback_plans = self._fell_back(plan)
        return book

    def _fell_back(self, plan):
        fallback = shorthand(self._governor_config.fallback)
        return int(isinstance(self._backend, Sqp) and plan.solver == fallback)

    def _book_value(self, context):
        return GovernorDiagnostics(
            context.get_discrete_state(self._book).CopyToVector()
        )

    def failed_replans(self, context):
        """Re-plans in ``context`` that found no trajectory (the old plan was kept)."""
        return int(self._book_value(context).failed_replans)

    def get_plan(self, context) -> ReferencePlan:
        """The plan held in ``context`` (the current one after any re-plan)."""
        n, m = self.model.num_states, self.model.num_inputs
        return ReferencePlan(
            context.get_discrete_state(self._plan_states).CopyToVector().reshape(-1, n),
            context.get_discrete_state(self._plan_inputs).CopyToVector().reshape(-1, m),
            float(self._book_value(context).plan_cost),
        )

    def _store_plan(self, discrete_state, plan):
        discrete_state.get_mutable_vector(self._plan_states).SetFromVector(
            plan.states.ravel()
        )
        discrete_state.get_mutable_vector(self._plan_inputs).SetFromVector(
            plan.inputs.ravel()
        )

    def _target_value(self, context):
        if self._target_port.HasValue(context):
            return self._target_port.Eval(context)
        return context.get_discrete_state(self._target).CopyToVector()

    def _programs(self, context):
        """The context's programs: the solver's and, for the SQP, the
        fallback's."""
        if isinstance(self._backend, Sqp):
            return self._program(context), self._fallback_program(context)
        return (self._program(context),)

    def _initialize(self, context, discrete_state):
        if self._target_port.HasValue(context):
            # Build the programs a re-plan solves now, as a real-time loop
            # allocates: not inside the first re-plan's sample.
            self._programs(context)
        x0 = eval_state(self, self._state_port, context)
        target = self._target_value(context)
        if not all_finite(target):
            raise ValueError(
                f"target={target.tolist()} is invalid at initialization; allowed: "
                "a finite set-point x^s"
            )
        if np.array_equal(x0, self.model.initial_state) and np.array_equal(
            target, self.model.state_setpoint
        ):
            plan = self._default_plan
        else:
            plan = self.plan(x0, target, *self._programs(context))
        self._store_plan(discrete_state, plan)
        discrete_state.get_mutable_vector(self._book).SetFromVector(
            self._initial_book(plan)[:]
        )
        discrete_state.get_mutable_vector(self._target).SetFromVector(target)
        return EventStatus.Succeeded()

    def _advance(self, context, discrete_state):
        book = self._book_value(context)
        book.step += 1
        target = self._target_value(context)
        if not np.array_equal(target, context.get_discrete_state(self._target).value()):
            if not all_finite(target):
                # A NaN reaches the program's constraints, where Drake asserts
                # and ends the process: refused, the plan kept, each sample.
                book.refused_targets += 1
                discrete_state.get_mutable_vector(self._book).SetFromVector(book[:])
                return
            # Re-plan from the reference point the MPC would track next.
            x_next = self._preview(context, book.step)[0][0]
            try:
                plan = self.plan(x_next, target, *self._programs(context))
            except (RuntimeError, ValueError):  # infeasible, or the solver raised
                book.failed_replans += 1  # keep following the old plan
            else:
                self._store_plan(discrete_state, plan)
                book.plan_start, book.plan_cost = book.step, plan.cost
                book.fallback_plans += self._fell_back(plan)
            discrete_state.get_mutable_vector(self._target).SetFromVector(target)
        discrete_state.get_mutable_vector(self._book).SetFromVector(book[:])

    def preview(self, context):
        """(x^r_{t..t+N}, u^r_{t..t+N−1}) at the context's step t."""
        return self._preview(context)

    def _preview(self, context, step=None):
        book = self._book_value(context)
        step = book.step if step is None else step
        return reference_preview(
            self.get_plan(context),
            int(round(step - book.plan_start)),
            self.preview_horizon,
        )

    def _calc_states(self, context, output):
        output.SetFromVector(self.preview(context)[0].ravel())

    def _calc_inputs(self, context, output):
        output.SetFromVector(self.preview(context)[1].ravel())


def reference_preview(plan: ReferencePlan, step: int, horizon: int):
    """(x^r_{t..t+N}, u^r_{t..t+N−1}) of ``plan`` at step t, held at the end."""
    last = plan.states.shape[0] - 1
    rows = np.minimum(np.arange(step, step + horizon + 1), last)
    return plan.states[rows], plan.inputs[rows[:-1]]
