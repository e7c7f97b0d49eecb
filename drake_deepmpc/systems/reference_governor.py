"""The reference governor: Algorithm 2, eq. (8), on tightened constraints."""

from __future__ import annotations

import contextlib
import copy
import pickle
import time
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from drake_deepmpc.numerics import all_finite
from drake_deepmpc.optimization import make_trajectory_program
from drake_deepmpc.optimization.backends import Sqp, shorthand
from drake_deepmpc.systems.context_scratch import (
    declare_context_scratch,
    declare_model_scratch,
    declare_program_scratch,
)
from drake_deepmpc.systems.state_input import eval_state
from drake_deepmpc.systems.tracking_mpc import reduced_input_bounds
from drake_deepmpc.validation import box_text
from drake_deepmpc.worker_process import SharedWorker

#: The largest defect |x_{i+1} − f̄(x_i, u_i)| an SQP plan may keep (its last
#: QP holds the dynamics linearized about the previous iterate, exact to
#: about the square of the last step).
_PLAN_DEFECT_TOLERANCE = 1e-6

#: As the model's check of (x^s, u^s): the largest |x^s − f̄(x^s, u^s)| of a
#: set-point the governor accepts.
_EQUILIBRIUM_TOLERANCE = 1e-8

#: Why a ``target`` is refused; ``governor_diagnostics.refusal`` shows the
#: reason of the target on the port as its position here plus one (0: none
#: refused), and ``refused_<reason>`` counts the refused targets of each.
REFUSAL_REASONS = ("nonfinite", "outside", "not_equilibrium", "unreachable")

_REASON_WORDS = {
    "nonfinite": "not finite",
    "outside": "outside X_r",
    "not_equilibrium": "not an equilibrium held inside U_r",
    "unreachable": "unreachable (eq. 8 found no trajectory)",
}

#: The ``governor_diagnostics`` output port (and the governor's bookkeeping):
#: the sample ``step`` t, the step ``plan_start`` at which the current plan
#: starts (0, or that of the last re-plan), ``plan_cost`` (eq. 8),
#: ``fallback_plans`` (plans, the initial one included, that the fallback NLP
#: solver found after the exact SQP did not converge); ``refusal``, the code
#: of :data:`REFUSAL_REASONS` of the ``target`` on the port now (0: it is the
#: plan's, or pending), and ``refused_<reason>`` the targets refused so far
#: for each reason, each new value once however many samples it stays on the
#: port (the samples are those with ``refusal`` > 0); ``replan_switch``, the
#: sample at which the pending re-plan switches in (0: none). Measurements of
#: the wall clock, which nothing else reads: ``replan_ms_max`` (the longest
#: re-plan), ``replan_overruns`` (background re-plans longer than their
#: window ``governor.replan_delay``·Ts) and ``replan_wait_ms`` (how long
#: switch samples have waited for their re-plan, in total).
GovernorDiagnostics = namedview(
    "GovernorDiagnostics",
    [
        "step",
        "plan_start",
        "plan_cost",
        "fallback_plans",
        "refusal",
        *(f"refused_{reason}" for reason in REFUSAL_REASONS),
        "replan_switch",
        "replan_ms_max",
        "replan_overruns",
        "replan_wait_ms",
    ],
)


class RefusedTargetWarning(RuntimeWarning):
    """A run's reference governor refused some targets (see
    :func:`refused_targets_warning`)."""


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
    contain it) and the set-point lies in X_r (its input: setpoint_problem)."""
    outside = np.any(model.state_lower > 0) or np.any(model.state_upper < 0)
    if config.governor.tightening_center == "origin" and outside:
        raise ValueError(
            "governor.tightening_center='origin' scales the box X about the "
            f"origin, so X must contain it: state_lower={model.state_lower}, "
            f"state_upper={model.state_upper}; allowed: X containing the origin, "
            "or governor.tightening_center 'box_center' or 'setpoint'"
        )
    lo, hi, _ = tightened_sets(model, config)
    xs = model.state_setpoint
    if np.any(xs < lo) or np.any(xs > hi):
        raise ValueError(
            f"state_setpoint={xs.tolist()} lies outside the tightened "
            f"X_r=[{lo.tolist()}, {hi.tolist()}]; allowed: inside X_r (raise "
            "governor.tightening towards 1)"
        )


def _coordinates_outside(model, symbol, x, lo, hi, bound_format):
    """ "symbol[i] (name) = x_i not in [lo_i, hi_i]" for each coordinate of x
    outside [lo, hi] (the bounds in ``bound_format``), joined; "" if none."""
    return ", ".join(
        f"{symbol}[{i}] ({model.state_names[i]}) = {x[i]:g} not in "
        f"[{lo[i]:{bound_format}}, {hi[i]:{bound_format}}]"
        for i in np.flatnonzero(~((x >= lo) & (x <= hi)))
    )


def _rounded(values):
    return np.round(np.asarray(values, dtype=float), 4).tolist()


def setpoint_problem(model, config, xs, sets=None):
    """Why ``xs`` cannot be the governor's set-point x^s, found before any
    solve, or None.

    In this order: x^s not finite; outside X_r; not an equilibrium of f̄
    (g(x^s) singular, or x^s − f̄(x^s, u^s) > 1e-8 with u^s = g(x^s)^†(x^s −
    f(x^s)), ``model.equilibrium_input``); or held only by a u^s outside U,
    outside Ū (what the learning authority leaves) or outside U_r.

    Args:
        sets: ``tightened_sets(model, config)`` if the caller has them.

    Returns:
        (reason, message): the reason one of :data:`REFUSAL_REASONS` (all
        but "unreachable", which only a solve finds), the message what is
        wrong and what is allowed.
    """
    xs = np.asarray(xs, dtype=float)
    if not all_finite(xs):
        return "nonfinite", "it is not finite; allowed: a finite set-point x^s"
    lo, hi, u_r = sets or tightened_sets(model, config)
    coordinates = _coordinates_outside(model, "x^s", xs, lo, hi, ".4g")
    if coordinates:
        return "outside", (
            f"it lies outside the tightened X_r=[{_rounded(lo)}, {_rounded(hi)}] "
            f"({coordinates}); allowed: inside X_r (raise governor.tightening "
            "towards 1 for a larger X_r)"
        )
    try:
        g = np.asarray(model.g(xs), dtype=float)
        s = np.linalg.svd(g, compute_uv=False)
        if not s[-1] > 1e-12 * max(s[0], 1.0):
            return "not_equilibrium", (
                f"g(x^s) is singular there (singular values {_rounded(s)}): no "
                "input holds x^s; allowed: an x^s where g is left-invertible"
            )
        us = model.equilibrium_input(xs)
        residual = xs - model.nominal_dynamics(xs, us)
    except (ArithmeticError, ValueError) as error:
        return "not_equilibrium", (
            f"f̄ cannot be evaluated there ({error}); allowed: an equilibrium of "
            "f̄ inside X"
        )
    if not np.all(np.abs(residual) <= _EQUILIBRIUM_TOLERANCE):
        return "not_equilibrium", (
            "it is not an equilibrium of the nominal dynamics: x^s − f̄(x^s, "
            f"u^s) = {residual.tolist()} with u^s = g(x^s)^†(x^s − f(x^s)) = "
            f"{us.tolist()}, more than {_EQUILIBRIUM_TOLERANCE:g} off; allowed: "
            "an x^s that some input holds, f̄(x^s, u^s) = x^s (e.g. a state at "
            "rest)"
        )
    for name, (lower, upper), fix in (
        (
            "U",
            (model.input_lower, model.input_upper),
            "an x^s that an input inside U holds",
        ),
        (
            "Ū",
            reduced_input_bounds(model, config.learning_authority),
            f"u^s inside Ū = U less the learning authority u^a_max = "
            f"{config.learning_authority:g}: lower learning_authority",
        ),
        (
            "U_r",
            u_r,
            f"u^s inside U_r = governor.tightening ({config.governor.tightening:g}) "
            "× Ū: raise governor.tightening towards 1 or lower learning_authority",
        ),
    ):
        if np.any(us < lower) or np.any(us > upper):
            return "not_equilibrium", (
                f"holding it takes u^s = {_rounded(us)}, outside {name} = "
                f"{box_text(lower, upper)}; allowed: {fix}"
            )
    return None


def refused_targets_warning(controller, diagnostics, time_step):
    """The end-of-run warning of a governor whose run refused targets or
    overran background re-plans, or None.

    Args:
        controller: The controller's name, for the text.
        diagnostics: The run's last :data:`GovernorDiagnostics` (or its
            vector).
        time_step: Ts [s], for the re-plan window.
    """
    book = GovernorDiagnostics(np.array(diagnostics[:], dtype=float))
    counts = {
        reason: int(getattr(book, f"refused_{reason}")) for reason in REFUSAL_REASONS
    }
    lines = []
    total = sum(counts.values())
    if total:
        reasons = ", ".join(
            f"{count} {_REASON_WORDS[reason]}"
            for reason, count in counts.items()
            if count
        )
        lines.append(
            f"the reference governor of {controller} refused {total} target"
            f"{'s' * (total != 1)} ({reasons}); the previous plan was kept each "
            "time. A target is taken when it is finite, inside X_r, an "
            "equilibrium of f̄ held by an input inside U_r and reachable within "
            "governor.horizon steps (governor_diagnostics.refusal flags the "
            "samples a refused target was on the port)."
        )
    overruns = int(book.replan_overruns)
    if overruns:
        lines.append(
            f"{overruns} background re-plan{'s' * (overruns != 1)} of {controller}'s "
            "reference governor took longer than their window (longest "
            f"{book.replan_ms_max:.0f} ms): in real time their switch samples "
            "waited for them. "
            "Raise governor.replan_delay (one sample is "
            f"{1e3 * time_step:g} ms)."
        )
    return "\n".join(lines) or None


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
    where it does not converge; see :meth:`plan`). ``state`` and ``target``
    have no direct feedthrough: the outputs depend only on the plan and the
    step counter in the discrete state.

    When the optional ``target`` input (a new x^s) changes at sample t, the
    governor first checks it (:func:`setpoint_problem`): a target that is not
    finite, lies outside X_r or is no equilibrium of f̄ held inside U_r is
    refused. Otherwise it re-plans (the paper's tracking case) from the old
    plan's reference point at the switch sample s = t + 1 +
    ``governor.replan_delay``, in a worker thread, and the new plan is
    followed from s on; a re-plan that finds no trajectory refuses its target
    (unreachable). A refused target keeps the old plan and is counted once
    per new value: it costs nothing while it stays on the port. The plan at s
    is a function of the Context's state alone, so a run is the same however
    long the thread takes; a re-plan not done by s is waited for there (and
    counted in ``replan_overruns`` when it took longer than its window). One
    re-plan is pending at a time: a target that changes meanwhile is read
    after the switch. With ``replan_delay`` 0 the re-plan runs inside sample t
    and switches at t + 1.

    With ``governor.replan_worker: process`` the re-plan runs in one spawned
    worker process shared by every governor (:data:`_REPLAN_WORKER`), which
    shares no interpreter lock with the loop: SNOPT's solve, which holds the
    lock for tens of ms at a time, then slows no sample. The worker builds
    the programs once per (model, config) and returns the same plan, to the
    bit. The model must pickle (checked at construction, a ``ValueError``
    naming the field); a re-plan whose worker dies is solved in its switch
    sample instead (the same plan, that sample then long), and the next one
    starts a new worker.

    ``state_reference`` stacks x^r_{t..t+N} ((N+1)·n) and ``input_reference``
    stacks u^r_{t..t+N−1} (N·m), holding the final point past the plan's end;
    ``governor_diagnostics`` is a :data:`GovernorDiagnostics`. At
    initialization a ``target`` other than the model's x^s is checked as at
    run time and refused with a ``ValueError`` naming the cause; the model's
    x^s is checked so at construction. Each Context has its own programs for
    re-plans (the solver's and, for the SQP, the fallback's), built at
    initialization when ``target`` is connected.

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
        self._config = copy.deepcopy(config)
        self._Q = np.diag(config.mpc.state_weights)
        self._R = np.diag(config.mpc.input_weights)
        self._governor_config = self._config.governor
        self._backend = config.governor.backend()
        self._sets = tightened_sets(model, config)
        problem = setpoint_problem(model, config, model.state_setpoint, self._sets)
        if problem is not None:
            raise ValueError(
                f"state_setpoint={model.state_setpoint.tolist()} is invalid: "
                f"{problem[1]}"
            )
        self._program = declare_program_scratch(self, self.make_program)
        self._fallback_program = declare_program_scratch(
            self, lambda: self.make_program(self._governor_config.fallback)
        )
        # The targets' checks evaluate f and g: a Context's own model.
        self._checked_model = declare_model_scratch(self, model)
        self._delay = self._governor_config.replan_delay
        in_process = bool(self._delay) and (
            self._governor_config.replan_worker == "process"
        )
        if in_process:
            _check_pickles(model)  # before the default plan's solve
        # One worker thread: a Context's re-plans, which share its programs,
        # run one after the other. With replan_worker "process" they run in
        # the shared worker process instead (see _worker_planner).
        self._replan_threads = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="reference_governor")
            if self._delay and not in_process
            else None
        )
        self._replan_job = declare_context_scratch(
            self, _ReplanJob, "the background re-plan of a Context's pending request"
        )

        n, m = model.num_states, model.num_inputs
        self._default_plan = self._checked_default_plan(default_plan)
        # What the worker process builds this governor's programs from.
        self._worker_payload = self._prepared_worker_payload() if in_process else None
        self._plan_states = self.DeclareDiscreteState(
            BasicVector(self._default_plan.states.ravel())
        )
        self._plan_inputs = self.DeclareDiscreteState(
            BasicVector(self._default_plan.inputs.ravel())
        )
        self._book = self.DeclareDiscreteState(
            BasicVector(self._initial_book(self._default_plan)[:])
        )
        # The x^s of the plan in force.
        self._target = self.DeclareDiscreteState(BasicVector(model.state_setpoint))
        # The pending re-plan: [x^r at its switch sample, its target].
        self._request = self.DeclareDiscreteState(BasicVector(np.zeros(2 * n)))
        # The last target refused: [its reason's code, the target].
        self._refused = self.DeclareDiscreteState(BasicVector(np.zeros(1 + n)))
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

    def make_programs(self):
        """New programs for :meth:`plan`: the solver's and, for the SQP, the
        fallback's."""
        if isinstance(self._backend, Sqp):
            return self.make_program(), self.make_program(
                self._governor_config.fallback
            )
        return (self.make_program(),)

    def _prepared_worker_payload(self):
        """The pickled (model, config, default plan) that the worker process
        builds this governor's programs from, built there now (the first
        re-plan then builds nothing)."""
        # The worker's governor plans inside its own call: no thread of its
        # own, and no worker process of its own.
        config = copy.deepcopy(self._config)
        config.governor.replan_delay = 0
        payload = pickle.dumps((self.model, config, self._default_plan))
        try:
            _REPLAN_WORKER.worker().submit(_prepare_worker, payload).result()
        except BrokenProcessPool:
            raise RuntimeError(
                "governor.replan_worker='process': the re-plan worker process "
                "died while building the governor's programs"
            ) from None
        except Exception as error:
            raise ValueError(
                f"governor.replan_worker='process' is invalid: the model does "
                f"not reach the re-plan worker process ({error!r}); allowed: a "
                "model whose class is defined in an importable file (not in a "
                "notebook), or governor.replan_worker 'thread'"
            ) from None
        return payload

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
        coordinates = _coordinates_outside(model, "x_0", x0, lo, hi, "g")
        if coordinates:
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

    def diagnostics(self, context):
        """The :data:`GovernorDiagnostics` of ``context`` (its output port's value)."""
        return self._book_value(context)

    def replan_wait(self, context):
        """[s] how long the switch samples of ``context`` have waited for
        their background re-plans so far (a measurement)."""
        return 1e-3 * float(self._book_value(context).replan_wait_ms)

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
        """The context's programs (as :meth:`make_programs`)."""
        if isinstance(self._backend, Sqp):
            return self._program(context), self._fallback_program(context)
        return (self._program(context),)

    def _initialize(self, context, discrete_state):
        # A re-plan from an earlier run of this Context may still be solving
        # on its programs, which the plan below uses.
        self._replan_job(context).settle()
        if self._target_port.HasValue(context) and self._worker_payload is None:
            # Build the programs a re-plan solves now, as a real-time loop
            # allocates: not inside the first re-plan's sample. (The worker
            # process has its own; the Context's then serve only a re-plan
            # whose worker died.)
            self._programs(context)
        x0 = eval_state(self, self._state_port, context)
        target = self._target_value(context)
        if not np.array_equal(target, self.model.state_setpoint):
            problem = setpoint_problem(
                self._checked_model(context), self._config, target, self._sets
            )
            if problem is not None:
                raise ValueError(
                    f"target={target.tolist()} is invalid at initialization: "
                    f"{problem[1]}"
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
        for index in (self._request, self._refused):
            discrete_state.get_mutable_vector(index).SetZero()
        return EventStatus.Succeeded()

    def _advance(self, context, discrete_state):
        book = self._book_value(context)
        book.step += 1
        if book.replan_switch:
            request = context.get_discrete_state(self._request).CopyToVector()
            if self._delay:
                # A clone of a Context carries the request but not its job.
                self._start_replan(context, request)
        else:
            request = self._read_target(context, discrete_state, book)
        if book.replan_switch and book.step >= book.replan_switch:
            self._switch(context, discrete_state, book, request)
        discrete_state.get_mutable_vector(self._book).SetFromVector(book[:])

    def _read_target(self, context, discrete_state, book):
        """The re-plan request for the ``target`` on the port, or None when
        it is the plan's, refused before or refused now."""
        target = self._target_value(context)
        if np.array_equal(target, context.get_discrete_state(self._target).value()):
            # A refused value that comes back later is a new refusal.
            discrete_state.get_mutable_vector(self._refused).SetZero()
            book.refusal = 0
            return None
        refused = context.get_discrete_state(self._refused).value()
        if refused[0] and np.array_equal(target, refused[1:], equal_nan=True):
            book.refusal = refused[0]
            return None
        problem = setpoint_problem(
            self._checked_model(context), self._config, target, self._sets
        )
        if problem is not None:
            # A NaN would reach the program's constraints, where Drake asserts
            # and ends the process; the others cannot be planned to.
            self._refuse(discrete_state, book, problem[0], target)
            return None
        # The new plan starts from the reference point the MPC will track at
        # the switch, which the plan in force already fixes.
        book.replan_switch = book.step + self._delay
        start = self._preview(context, book.replan_switch)[0][0]
        request = np.concatenate([start, target])
        discrete_state.get_mutable_vector(self._request).SetFromVector(request)
        book.refusal = 0
        if self._delay:
            self._start_replan(context, request)
        return request

    def _start_replan(self, context, request):
        job = self._replan_job(context)
        if job.holds(request):
            return
        job.settle()  # one re-plan at a time on the Context's programs
        request = request.copy()
        if self._worker_payload is None:
            future = self._replan_threads.submit(
                self._timed_replan, self._programs(context), request
            )
        else:
            future = _REPLAN_WORKER.submit(
                _replan_in_worker, self._worker_payload, request
            )
        job.submit(request, future)

    def _refuse(self, discrete_state, book, reason, target):
        code = REFUSAL_REASONS.index(reason) + 1
        field = f"refused_{reason}"
        setattr(book, field, getattr(book, field) + 1)
        book.refusal = code
        discrete_state.get_mutable_vector(self._refused).SetFromVector(
            np.concatenate([[code], target])
        )

    def _switch(self, context, discrete_state, book, request):
        """Follows the pending re-plan from this sample on, or refuses its
        target as unreachable when it found no trajectory."""
        if self._delay:
            plan, duration, waited = self._replan_job(context).result(
                # A re-plan whose worker process died: the same pure function
                # here, on the Context's programs.
                lambda: self._timed_replan(self._programs(context), request)
            )
            book.replan_overruns += duration > self._delay * self.model.time_step
            book.replan_wait_ms += 1e3 * waited
        else:
            plan, duration = self._timed_replan(self._programs(context), request)
        book.replan_ms_max = max(book.replan_ms_max, 1e3 * duration)
        book.replan_switch = 0
        target = request[self.model.num_states :]
        if plan is None:
            self._refuse(discrete_state, book, "unreachable", target)
            return
        self._store_plan(discrete_state, plan)
        book.plan_start, book.plan_cost = book.step, plan.cost
        book.fallback_plans += self._fell_back(plan)
        discrete_state.get_mutable_vector(self._target).SetFromVector(target)

    def _timed_replan(self, programs, request):
        """(plan or None when eq. 8 found none, its wall time [s]) of a
        re-plan ``request`` [start, target] on ``programs`` (a Context's, or
        the worker process's): a pure function of the request, run in the
        sample, the worker thread or the worker process."""
        start = time.perf_counter()
        n = self.model.num_states
        try:
            plan = self.plan(request[:n], request[n:], *programs)
        except (RuntimeError, ValueError):  # infeasible, or the solver raised
            plan = None
        return plan, time.perf_counter() - start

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


class _ReplanJob:
    """A Context's background re-plan: its request and the worker's future.

    Scratch memory, not state: the request lives in the Context's discrete
    state and the re-plan is a pure function of it, so a Context without
    the job (a clone) starts it again and follows the same plan.
    """

    def __init__(self):
        self.request = None
        self._future = None

    def holds(self, request):
        return self.request is not None and np.array_equal(self.request, request)

    def submit(self, request, future):
        self.request, self._future = request, future

    def result(self, in_sample):
        """(plan or None, its wall time, how long this call waited) [s]; a
        re-plan whose worker process died is ``in_sample()`` instead."""
        start = time.perf_counter()
        try:
            plan, duration = self._future.result()
        except BrokenProcessPool:
            waited = time.perf_counter() - start
            plan, duration = in_sample()
            return plan, duration, waited
        return plan, duration, time.perf_counter() - start

    def settle(self):
        """Waits until this job's re-plan, if any, is no longer solving (its
        answer, or error, kept for :meth:`result`)."""
        if self._future is not None:
            with contextlib.suppress(Exception):
                self._future.result()


def _check_pickles(model):
    try:
        pickle.dumps(model)
    except Exception as error:
        raise ValueError(
            "governor.replan_worker='process' is invalid for this model: a "
            f"re-plan in the worker process needs the model pickled ({error!r}); "
            "allowed: a model that pickles (a ControlAffineModel of Python "
            "functions, e.g. SkidSteerRobot; not Drake's MultibodyPlantModel or "
            "SystemModel, which hold pydrake Systems), or governor.replan_worker "
            "'thread'"
        ) from None


def _worker_ready():
    """What a new re-plan worker process runs first: this module's imports
    (pydrake's among them). Returns True."""
    return True


#: The worker process of ``governor.replan_worker: process``.
_REPLAN_WORKER = SharedWorker("governor.replan_worker", _worker_ready)

#: In the worker process: (governor, programs) by the payload they were built
#: from, the most recently used last. Scratch, as a Context's programs are:
#: a re-plan is a pure function of its payload and request, whatever the
#: programs solved before.
_worker_planners = {}

#: The payloads whose programs the worker keeps: a sweep builds governors on
#: many configs, and the skid-steer's pair of N_ref = 100 programs holds
#: ≈ 10 MB (measured).
_WORKER_PLANNERS_KEPT = 4


def _worker_planner(payload):
    """(governor, programs) in the worker process for ``payload``, built
    on its first use."""
    planner = _worker_planners.pop(payload, None)
    if planner is None:
        model, config, default_plan = pickle.loads(payload)
        governor = ReferenceGovernor(model, config, default_plan)
        planner = governor, governor.make_programs()
    _worker_planners[payload] = planner
    if len(_worker_planners) > _WORKER_PLANNERS_KEPT:
        del _worker_planners[next(iter(_worker_planners))]
    return planner


def _prepare_worker(payload):
    """Builds ``payload``'s programs in the worker process. Returns True."""
    _worker_planner(payload)
    return True


def _replan_in_worker(payload, request):
    """:meth:`ReferenceGovernor._timed_replan` of ``request`` in the worker
    process, on the programs of ``payload``."""
    governor, programs = _worker_planner(payload)
    return governor._timed_replan(programs, request)


def reference_preview(plan: ReferencePlan, step: int, horizon: int):
    """(x^r_{t..t+N}, u^r_{t..t+N−1}) of ``plan`` at step t, held at the end."""
    last = plan.states.shape[0] - 1
    rows = np.minimum(np.arange(step, step + horizon + 1), last)
    return plan.states[rows], plan.inputs[rows[:-1]]
