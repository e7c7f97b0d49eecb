"""Algorithm 2 of the paper: the reference trajectory of eq. (8), as a plain
object that pickles (the governor's worker process plans with a copy)."""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import numpy as np

from drake_deepmpc.optimization import make_trajectory_program
from drake_deepmpc.optimization.backends import Sqp, shorthand
from drake_deepmpc.planning.sets import (
    check_tightened_sets,
    coordinates_outside,
    setpoint_problem,
    tightened_sets,
)
from drake_deepmpc.validation import box_text

#: The largest defect |x_{i+1} − f̄(x_i, u_i)| an SQP plan may keep (its last
#: QP holds the dynamics linearized about the previous iterate, exact to
#: about the square of the last step).
_PLAN_DEFECT_TOLERANCE = 1e-6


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


class ReferencePlanner:
    """Plans (x^r, u^r) by Algorithm 2: eq. (8),

        min Σ_{i<N} ||x_i − x^s||²_Q + ||u_i − u^s||²_R

    over the nominal dynamics f̄, with x_0 given, x_N = x^s, x_{i+1} ∈ X_r and
    u_i ∈ U_r (:func:`~drake_deepmpc.planning.sets.tightened_sets`), by
    ``governor.solver``; with the exact-Hessian SQP, a plan it does not
    converge on is solved again by ``governor.fallback``.

    It holds no scratch: the programs a plan solves on are the caller's
    (:meth:`make_programs`: one pair per Context, or per worker process), so
    one planner serves any number of Contexts and threads, and it pickles
    when its model does.

    Args:
        model: The :class:`ControlAffineModel` (its f̄, X, U, x^s).
        config: A :class:`ControllerConfig` (governor horizon and tightening,
            the MPC's Q and R, and u^a_max for Ū).

    Raises:
        ValueError: if the sets are invalid (:func:`check_tightened_sets`)
            or the model's x^s cannot be a set-point (:meth:`target_problem`).
    """

    def __init__(self, model, config):
        config = config.resolved(model)
        check_tightened_sets(model, config)
        self.model = model
        self._config = copy.deepcopy(config)
        self._governor = self._config.governor
        self._Q = np.diag(config.mpc.state_weights)
        self._R = np.diag(config.mpc.input_weights)
        self._backend = config.governor.backend()
        self.sets = tightened_sets(model, config)
        problem = self.target_problem(model.state_setpoint)
        if problem is not None:
            raise ValueError(
                f"state_setpoint={model.state_setpoint.tolist()} is invalid: "
                f"{problem[1]}"
            )

    @property
    def horizon(self) -> int:
        """N_ref, the plan's length in samples."""
        return self._governor.horizon

    def target_problem(self, target, model=None):
        """Why ``target`` cannot be planned to, found before any solve, or
        None: :func:`~drake_deepmpc.planning.sets.setpoint_problem` on this
        planner's sets, evaluated on ``model`` (a Context's copy of the
        model; None: the planner's own).

        Args:
            target: The set-point x^s.
            model: The model to evaluate it on, or None.
        """
        return setpoint_problem(model or self.model, self._config, target, self.sets)

    def make_program(self, backend=None):
        """A new program of eq. (8) on X_r and U_r (x_0 and x_N set per plan)
        for ``backend`` (None: ``governor.solver``'s).

        Args:
            backend: An optimization backend, or None.
        """
        gov = self._governor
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
        lo, hi, u_bounds = self.sets
        for i in range(1, gov.horizon):
            program.set_state_bounds(i, lo, hi)
        for i in range(gov.horizon):
            program.set_input_bounds(i, *u_bounds)
        return program

    def make_programs(self):
        """New programs for :meth:`plan`: the solver's and, for the SQP, the
        fallback's."""
        if isinstance(self._backend, Sqp):
            return self.make_program(), self.make_program(self._governor.fallback)
        return (self.make_program(),)

    def fell_back(self, plan) -> bool:
        """Whether ``plan`` is the fallback's, after the SQP did not converge.

        Args:
            plan: A :class:`ReferencePlan` of this planner.
        """
        fallback = shorthand(self._governor.fallback)
        return isinstance(self._backend, Sqp) and plan.solver == fallback

    def plan(self, x0, target, program=None, fallback_program=None) -> ReferencePlan:
        """Algorithm 2 from ``x0`` to the set-point ``target``. With
        ``governor.solver: sqp``, a plan on which the SQP does not converge
        is solved again by ``governor.fallback`` (the plan's ``solver``
        says so).

        Args:
            x0: The measured state x_0.
            target: The set-point x^s.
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
            solution = _solve(program, x0, xs, us)
        except (RuntimeError, ValueError):
            if not sqp:
                raise
            solution = None  # the SQP raised: the fallback plans
        if sqp:
            if solution is not None and _converged(program.model, solution):
                # x_0 and x_N exactly x_0 and x^s, every knot in X_r and U_r.
                solution = program.clip_to_bounds(solution)
            else:
                fallback = self._governor.fallback
                solver = shorthand(fallback)
                fallback_program = fallback_program or self.make_program(fallback)
                solution = _solve(fallback_program, x0, xs, us)
        N = program.horizon
        if not solution.success:
            lo, hi, (u_lo, u_hi) = self.sets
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

    def replan(self, request, programs):
        """(plan or None when eq. 8 found none, its wall time [s]) of a
        re-plan ``request`` [start, target] on ``programs`` (from
        :meth:`make_programs`): a pure function of the request, whether it
        runs in the sample, a thread or the worker process.

        Args:
            request: [start, target], the 2n-vector of the re-plan's x_0 and x^s.
            programs: (program, fallback program), as :meth:`plan` takes them.
        """
        start = time.perf_counter()
        n = self.model.num_states
        try:
            plan = self.plan(request[:n], request[n:], *programs)
        except (RuntimeError, ValueError):  # infeasible, or the solver raised
            plan = None
        return plan, time.perf_counter() - start

    def _check_setpoint_input(self, xs, us):
        # The plan ends holding (x^s, u^s), which U_r must allow.
        _, _, (u_lo, u_hi) = self.sets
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
        coordinates = coordinates_outside(model, "x_0", x0, lo, hi, "g")
        if coordinates:
            raise InfeasibleReferenceError(
                f"the initial state x_0={x0.tolist()} lies outside X ({coordinates}"
                f"); allowed: inside X=[{lo.tolist()}, {hi.tolist()}]. At "
                "initialization the governor plans from the measured x_0 (the "
                "plant's state): set it inside X."
            )


def _solve(program, x0, xs, us):
    """Eq. (8) from x_0 to x^s on ``program``, from the straight line."""
    N = program.horizon
    program.set_state_bounds(0, x0, x0)
    program.set_state_bounds(N, xs, xs)
    program.set_reference(np.tile(xs, (N + 1, 1)), np.tile(us, (N, 1)))
    return program.solve(np.linspace(x0, xs, N + 1), np.tile(us, (N, 1)))


def _converged(model, solution):
    """The SQP stopped on its tolerance on a plan that keeps f̄."""
    X, U = solution.states, solution.inputs
    defect = X[1:] - model.nominal_dynamics_batch(X[:-1], U)
    return solution.converged and bool(np.all(np.abs(defect) <= _PLAN_DEFECT_TOLERANCE))


def reference_preview(plan: ReferencePlan, step: int, horizon: int):
    """(x^r_{t..t+N}, u^r_{t..t+N−1}) of ``plan`` at step t, held at the end.

    Args:
        plan: The :class:`ReferencePlan`.
        step: t, the plan's sample.
        horizon: N.

    Returns:
        (x^r (N+1, n), u^r (N, m)): views of the plan's rows while the preview
        lies inside it, copies once it holds the end.
    """
    last = plan.states.shape[0] - 1
    if 0 <= step and step + horizon <= last:
        end = step + horizon
        return plan.states[step : end + 1], plan.inputs[step:end]
    rows = np.minimum(np.arange(step, step + horizon + 1), last)
    return plan.states[rows], plan.inputs[rows[:-1]]
