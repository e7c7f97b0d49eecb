"""The trajectory problem both optimizers share, as a Drake `MathematicalProgram`.

Decision variables x_0..x_N and u_0..u_{N-1}, box bounds on each knot and the
tracking cost Σ ||x_i − x^r_i||²_Q + ||u_i − u^r_i||²_R + ||x_N − x^r_N||²_{Q_f};
the dynamics are added by :mod:`~drake_deepmpc.optimization.nlp` (exact) or
:mod:`~drake_deepmpc.optimization.sqp` (linearized). The program is built once;
later solves change only bounds, coefficients and the initial guess.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pydrake.solvers import MathematicalProgram, SolutionResult


@dataclass
class TrajectorySolution:
    """The result of one solve (arrays are copies owned by the caller)."""

    states: np.ndarray  # (N+1, n)
    inputs: np.ndarray  # (N, m)
    success: bool
    status: SolutionResult
    cost: float
    solve_time: float  # wall time [s] of the solver call
    iterations: int = 1  # QPs solved (SQP); 1 for an NLP (one solver call)
    # The solve did what its backend asks. An NLP: its solver's success. The
    # SQP: it stopped on its step tolerance, not on its QP limit, or, with
    # tolerance 0 (the real-time iteration), took its k QPs.
    converged: bool = False


class ProblemData(NamedTuple):
    """The box bounds and the reference the setters of a
    :class:`TrajectoryProblem` put, as read-only views that follow later
    setters (what the condensed QP reads instead of the bindings)."""

    state_lower: np.ndarray  # (N+1, n)
    state_upper: np.ndarray  # (N+1, n)
    input_lower: np.ndarray  # (N, m)
    input_upper: np.ndarray  # (N, m)
    state_reference: np.ndarray  # x^r (N+1, n)
    input_reference: np.ndarray  # u^r (N, m)


class TrajectoryProblem:
    """Variables, box bounds and the tracking cost
    Σ ||x_i − x^r_i||²_Q + ||u_i − u^r_i||²_R + ||x_N − x^r_N||²_{Q_f}.

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`.
        horizon: N.
        Q: Stage state weight (n x n).
        R: Stage input weight (m x m).
        Qf: Terminal weight (n x n); zeros for none.
        one_tracking_cost: Whether the tracking cost is one quadratic cost on
            all of z (what the QP programs read back) rather than one per knot.
    """

    def __init__(self, model, horizon, Q, R, Qf, one_tracking_cost=False):
        self.model = model
        self.horizon = N = int(horizon)
        n, m = model.num_states, model.num_inputs
        self._n, self._m = n, m
        self._prog = prog = MathematicalProgram()
        self.x = prog.NewContinuousVariables(N + 1, n, "x")
        self.u = prog.NewContinuousVariables(N, m, "u")
        self._vars = np.concatenate([self.x.ravel(), self.u.ravel()])
        self._nx = nx = (N + 1) * n
        # What the setters put in the program, over z = (x, u). The bindings
        # are brought up to date only when a Drake solver runs or someone
        # reads them (``_stale``): a condensed sample reads these arrays
        # alone and would otherwise pay, every sample, for updates it never
        # reads. Once someone has read the program (``_exposed``), they may
        # hold it and may have added to it: every setter then updates it at
        # once, and a condensed solve checks that it is the one built here.
        self._stale = self._exposed = False
        self._lower = np.full(self._vars.size, -np.inf)
        self._upper = np.full(self._vars.size, np.inf)
        #: Whether some x_i, i >= 1, has a finite bound (what a condensed
        #: backend refuses), kept by :meth:`set_state_bounds` rather than
        #: searched for at every solve.
        self.later_states_bounded = False
        self._state_reference = np.zeros((N + 1, n))
        self._input_reference = np.zeros((N, m))
        lower, upper = self._lower, self._upper
        #: The bounds and the reference, read-only (:class:`ProblemData`).
        self.data = ProblemData(
            lower[:nx].reshape(N + 1, n), upper[:nx].reshape(N + 1, n),
            lower[nx:].reshape(N, m), upper[nx:].reshape(N, m),
            self._state_reference.view(), self._input_reference.view(),
        )
        for view in self.data:
            view.flags.writeable = False
        # One binding for every bound (a solve's check of the program's
        # bindings stays short).
        self._bounds = prog.AddBoundingBoxConstraint(
            self._lower, self._upper, self._vars
        )
        # ||z − r||²_W = zᵀWz − 2(Wr)ᵀz + rᵀWr: fixed quadratic costs and one
        # linear cost that carries the reference, so a new reference is a
        # single coefficient update. The quadratic part is one cost per knot
        # (small autodiff gradients for the NLP solvers) or, for the QP
        # solvers, which read its Hessian's nonzeros, one cost on all of z.
        state_weights = [np.asarray(Q, float)] * N + [np.asarray(Qf, float)]
        self._state_weights = np.array(state_weights)
        self._input_weight = np.asarray(R, float)
        if one_tracking_cost:
            # Kept for the QP programs' own uses (the condensed cost, the
            # exact SQP's convexity check); the NLP's never needs it.
            self._tracking_hessian = self._tracking_cost_hessian()
            prog.AddQuadraticCost(
                self._tracking_hessian,
                np.zeros(self._vars.size),
                0.0,
                self._vars,
                is_convex=True,
            )
        else:
            for i, W in enumerate(state_weights):
                prog.AddQuadraticCost(
                    2.0 * W, np.zeros(n), 0.0, self.x[i], is_convex=True
                )
            for i in range(N):
                prog.AddQuadraticCost(
                    2.0 * self._input_weight,
                    np.zeros(m),
                    0.0,
                    self.u[i],
                    is_convex=True,
                )
        self._reference_cost = prog.AddLinearCost(
            np.zeros(self._vars.size), 0.0, self._vars
        )

    @property
    def prog(self):
        """The `MathematicalProgram`, with every setter's change applied.
        Add to it to extend the problem: every later solve solves it whole."""
        self._expose()
        return self._prog

    @property
    def bounds(self):
        """The binding of the box bounds on every x_i and u_i (change them
        through :meth:`set_state_bounds` and :meth:`set_input_bounds`)."""
        self._expose()
        return self._bounds

    @property
    def reference_cost(self):
        """The linear cost that carries the reference (change it through
        :meth:`set_reference`)."""
        self._expose()
        return self._reference_cost

    def _expose(self):
        self._exposed = True
        self._sync()

    def _changed(self):
        self._stale = True
        if self._exposed:
            self._sync()

    def _sync(self):
        if not self._stale:
            return
        self._bounds.evaluator().set_bounds(self._lower, self._upper)
        xr, ur = self._state_reference, self._input_reference
        Wx = np.matmul(self._state_weights, xr[:, :, None])[:, :, 0]
        Wu = ur @ self._input_weight.T
        constant = float(np.vdot(Wx, xr) + np.vdot(Wu, ur))
        gradient = -2.0 * np.concatenate([Wx.ravel(), Wu.ravel()])
        self._reference_cost.evaluator().UpdateCoefficients(gradient, constant)
        self._stale = False

    def _tracking_cost_hessian(self):
        N, n, m = self.horizon, self._n, self._m
        H = np.zeros((self._vars.size, self._vars.size))
        for i, W in enumerate(self._state_weights):
            H[i * n : (i + 1) * n, i * n : (i + 1) * n] = 2.0 * W
        for i in range(N):
            j = self._nx + i * m
            H[j : j + m, j : j + m] = 2.0 * self._input_weight
        return H

    def set_state_bounds(self, i, lower, upper):
        """Box bounds on x_i.

        Args:
            i: The knot, 0..N.
            lower: The lower bounds (n,).
            upper: The upper bounds (n,).
        """
        n = self._n
        self._set_bounds(slice(i * n, (i + 1) * n), lower, upper)
        if i:
            later = slice(n, self._nx)
            self.later_states_bounded = bool(
                np.isfinite(self._lower[later]).any()
                or np.isfinite(self._upper[later]).any()
            )

    def set_input_bounds(self, i, lower, upper):
        """Box bounds on u_i.

        Args:
            i: The knot, 0..N-1.
            lower: The lower bounds (m,).
            upper: The upper bounds (m,).
        """
        j = self._nx + i * self._m
        self._set_bounds(slice(j, j + self._m), lower, upper)

    def _set_bounds(self, variables, lower, upper):
        self._lower[variables], self._upper[variables] = lower, upper
        self._changed()

    def clip_to_bounds(self, solution: TrajectorySolution) -> TrajectorySolution:
        """``solution`` with every x_i and u_i clipped into the box bounds the
        setters put: away from them only by a solver's constraint tolerance.

        Args:
            solution: A :class:`TrajectorySolution` of this problem, clipped in place.
        """
        z = np.concatenate([solution.states.ravel(), solution.inputs.ravel()])
        X, U = self._unpack(np.minimum(np.maximum(z, self._lower), self._upper))
        solution.states, solution.inputs = X, U
        return solution

    def set_reference(self, state_reference, input_reference):
        """The tracked trajectory: x^r (N+1, n) and u^r (N, m).

        Args:
            state_reference: x^r (N+1, n).
            input_reference: u^r (N, m).
        """
        self._state_reference[...] = state_reference
        self._input_reference[...] = input_reference
        self._changed()

    def check_backend(self):
        """ValueError unless the backend can solve the program as it stands;
        a backend that solves the program whole always can."""

    def _solve_once(self, solver, options, guess) -> TrajectorySolution:
        return self._solve_with_result(solver, options, guess)[0]

    def _solve_with_result(self, solver, options, guess):
        start = time.perf_counter()
        self._sync()
        result = solver.Solve(self._prog, guess, options)
        elapsed = time.perf_counter() - start
        z = result.GetSolution(self._vars)
        X, U = self._unpack(z)
        solution = TrajectorySolution(
            states=X.copy(),
            inputs=U.copy(),
            success=bool(result.is_success()) and bool(np.all(np.isfinite(z))),
            status=result.get_solution_result(),
            cost=float(result.get_optimal_cost()),
            solve_time=elapsed,
        )
        solution.converged = solution.success
        return solution, result

    def _unpack(self, z):
        N, n, m = self.horizon, self._n, self._m
        return z[: self._nx].reshape(N + 1, n), z[self._nx :].reshape(N, m)


