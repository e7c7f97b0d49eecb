"""A trajectory-optimization `MathematicalProgram` over the nominal dynamics.

Shared by the reference governor (eq. 8) and the tracking MPC (eqs. 9–13):
decision variables x_0..x_N and u_0..u_{N-1}, the dynamics
x_{i+1} = f̄(x_i, u_i) as one vectorized constraint with analytic (or model
autodiff) Jacobians and a declared sparsity pattern, box bounds on each knot,
and a tracking cost. The program is built once; later solves change only
bounds, cost coefficients and the initial guess.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import (
    IpoptSolver,
    MathematicalProgram,
    SnoptSolver,
    SolverOptions,
)

NLP_SOLVERS = ("ipopt", "snopt")


@dataclass
class TrajectorySolution:
    """The result of one solve (arrays are copies owned by the caller)."""

    states: np.ndarray  # (N+1, n)
    inputs: np.ndarray  # (N, m)
    success: bool
    status: str
    cost: float
    solve_time: float  # wall time [s] of the solver call


def make_nlp_solver(name: str, max_iterations: int):
    """A Drake NLP solver and its options, by name ("ipopt" or "snopt")."""
    options = SolverOptions()
    if name == "ipopt":
        solver = IpoptSolver()
        options.SetOption(solver.id(), "print_level", 0)
        options.SetOption(solver.id(), "max_iter", int(max_iterations))
        options.SetOption(solver.id(), "tol", 1e-8)
        # The first-step coupling (eq. 10) moves the input box every sample;
        # keeping iterates strictly inside it costs nothing and helps IPOPT.
        options.SetOption(solver.id(), "bound_push", 1e-6)
    elif name == "snopt":
        solver = SnoptSolver()
        options.SetOption(solver.id(), "Major iterations limit", int(max_iterations))
        options.SetOption(solver.id(), "Major feasibility tolerance", 1e-9)
    else:
        raise ValueError(f"solver={name!r} is unknown; choose one of {NLP_SOLVERS}")
    if not solver.available():
        raise ValueError(f"solver={name!r} is not available in this Drake build")
    return solver, options


class TrajectoryProgram:
    """min Σ ||x_i − x^r_i||²_Q + ||u_i − u^r_i||²_R + ||x_N − x^r_N||²_{Q_f}
    subject to x_{i+1} = f̄(x_i, u_i) and box bounds on every x_i and u_i.

    Args:
        model: A :class:`ControlAffineModel`.
        horizon: N.
        Q: Stage state weight (n x n).
        R: Stage input weight (m x m).
        Qf: Terminal weight (n x n); zeros for none.
        solver: "ipopt" or "snopt".
        max_iterations: Solver iteration limit.
    """

    def __init__(self, model, horizon, Q, R, Qf, solver="ipopt", max_iterations=200):
        self.model = model
        self.horizon = N = int(horizon)
        n, m = model.num_states, model.num_inputs
        self._n, self._m = n, m
        self._solver, self._options = make_nlp_solver(solver, max_iterations)
        self.prog = prog = MathematicalProgram()
        self.x = prog.NewContinuousVariables(N + 1, n, "x")
        self.u = prog.NewContinuousVariables(N, m, "u")
        self._vars = np.concatenate([self.x.ravel(), self.u.ravel()])
        self._nx = (N + 1) * n

        rows, cols = self._jacobian_pattern()
        self._jac_rows, self._jac_cols = rows, cols
        self._identity = np.eye(self._vars.size)
        self.dynamics = prog.AddConstraint(
            self._dynamics_residual,
            lb=np.zeros(N * n),
            ub=np.zeros(N * n),
            vars=self._vars,
            description="nominal_dynamics",
        )
        self.dynamics.evaluator().SetGradientSparsityPattern(
            list(zip(rows.tolist(), cols.tolist()))
        )
        inf = np.full(n, np.inf)
        self.state_bounds = [
            prog.AddBoundingBoxConstraint(-inf, inf, self.x[i]) for i in range(N + 1)
        ]
        infu = np.full(m, np.inf)
        self.input_bounds = [
            prog.AddBoundingBoxConstraint(-infu, infu, self.u[i]) for i in range(N)
        ]
        # One small cost per knot: Drake evaluates each with gradients over its
        # own few variables, far cheaper than one dense cost over all of them.
        state_weights = [np.asarray(Q, float)] * N + [np.asarray(Qf, float)]
        self._state_hessians = [2.0 * W for W in state_weights]
        self._input_hessian = 2.0 * np.asarray(R, float)
        self.state_costs = [
            prog.AddQuadraticCost(H, np.zeros(n), 0.0, self.x[i], is_convex=True)
            for i, H in enumerate(self._state_hessians)
        ]
        self.input_costs = [
            prog.AddQuadraticCost(
                self._input_hessian, np.zeros(m), 0.0, self.u[i], is_convex=True
            )
            for i in range(N)
        ]

    def set_state_bounds(self, i, lower, upper):
        """Box bounds on x_i."""
        self.state_bounds[i].evaluator().set_bounds(lower, upper)

    def set_input_bounds(self, i, lower, upper):
        """Box bounds on u_i."""
        self.input_bounds[i].evaluator().set_bounds(lower, upper)

    def set_reference(self, state_reference, input_reference):
        """The tracked trajectory: x^r (N+1, n) and u^r (N, m)."""
        for cost, H, r in zip(self.state_costs, self._state_hessians, state_reference):
            _set_tracking_target(cost, H, r)
        for cost, r in zip(self.input_costs, input_reference):
            _set_tracking_target(cost, self._input_hessian, r)

    def solve(self, states_guess, inputs_guess) -> TrajectorySolution:
        """Solves from the initial guess (x (N+1, n), u (N, m))."""
        guess = np.concatenate([np.ravel(states_guess), np.ravel(inputs_guess)])
        start = time.perf_counter()
        result = self._solver.Solve(self.prog, guess, self._options)
        elapsed = time.perf_counter() - start
        z = result.GetSolution(self._vars)
        N, n, m = self.horizon, self._n, self._m
        return TrajectorySolution(
            states=z[: self._nx].reshape(N + 1, n).copy(),
            inputs=z[self._nx :].reshape(N, m).copy(),
            success=bool(result.is_success()) and bool(np.all(np.isfinite(z))),
            status=str(result.get_solution_result()),
            cost=float(result.get_optimal_cost()),
            solve_time=elapsed,
        )

    def _unpack(self, z):
        N, n, m = self.horizon, self._n, self._m
        return z[: self._nx].reshape(N + 1, n), z[self._nx :].reshape(N, m)

    def _dynamics_residual(self, z):
        if z.dtype != object:
            X, U = self._unpack(z)
            return (X[1:] - self.model.nominal_dynamics_batch(X[:-1], U)).ravel()
        values = ExtractValue(z).ravel()
        X, U = self._unpack(values)
        residual = (X[1:] - self.model.nominal_dynamics_batch(X[:-1], U)).ravel()
        A, B = self.model.nominal_jacobians_batch(X[:-1], U)
        J = np.zeros((residual.size, z.size))
        J[self._jac_rows, self._jac_cols] = self._jacobian_values(A, B)
        gradient = ExtractGradient(z)
        # Drake's NLP wrappers seed the variables with the identity; skip the
        # (costly, dense) chain rule in that case.
        if gradient.shape != self._identity.shape or not np.array_equal(
            gradient, self._identity
        ):
            J = J @ gradient
        return InitializeAutoDiff(residual, J)

    def _jacobian_pattern(self):
        # Residual block i is x_{i+1} - f̄(x_i, u_i): nonzeros in x_{i+1} (the
        # identity), x_i (−A_i, dense) and u_i (−B_i, dense).
        N, n, m = self.horizon, self._n, self._m
        rows, cols = [], []
        for i in range(N):
            r = i * n + np.arange(n)
            xi = i * n + np.arange(n)
            ui = self._nx + i * m + np.arange(m)
            rows.append(r)
            cols.append(xi + n)
            rr, cc = np.meshgrid(r, xi, indexing="ij")
            rows.append(rr.ravel())
            cols.append(cc.ravel())
            rr, cc = np.meshgrid(r, ui, indexing="ij")
            rows.append(rr.ravel())
            cols.append(cc.ravel())
        return np.concatenate(rows), np.concatenate(cols)

    def _jacobian_values(self, A, B):
        N, n = self.horizon, self._n
        return np.concatenate(
            [np.ones((N, n)), -A.reshape(N, -1), -B.reshape(N, -1)], axis=1
        ).ravel()


def _set_tracking_target(cost, H, target):
    # ½ zᵀHz − (Hr)ᵀz + ½ rᵀHr = ½ (z − r)ᵀ H (z − r).
    Hr = H @ target
    cost.evaluator().UpdateCoefficients(H, -Hr, 0.5 * target @ Hr, is_convex=True)
