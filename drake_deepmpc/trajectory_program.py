"""Trajectory-optimization `MathematicalProgram`s over the nominal dynamics.

Shared by the reference governor (eq. 8) and the tracking MPC (eqs. 9–13):
decision variables x_0..x_N and u_0..u_{N-1}, box bounds on each knot and a
tracking cost, plus the dynamics x_{i+1} = f̄(x_i, u_i), either

- exactly (:class:`TrajectoryProgram`, an NLP for SNOPT or IPOPT): one
  vectorized constraint with analytic (or model autodiff) Jacobians and a
  declared sparsity pattern; or
- linearized (:class:`LinearizedTrajectoryProgram`, a sparse QP for OSQP or
  Clarabel): x_{i+1} = A_i x_i + B_i u_i + c_i about a given trajectory, one
  QP per real-time iteration, k iterations for sequential quadratic
  programming.

Each program is built once; later solves change only bounds, coefficients and
the initial guess.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import (
    ClarabelSolver,
    IpoptSolver,
    MathematicalProgram,
    OsqpSolver,
    SnoptSolver,
    SolutionResult,
    SolverOptions,
)

NLP_SOLVERS = ("snopt", "ipopt")
QP_SOLVERS = ("osqp", "clarabel")


@dataclass
class TrajectorySolution:
    """The result of one solve (arrays are copies owned by the caller)."""

    states: np.ndarray  # (N+1, n)
    inputs: np.ndarray  # (N, m)
    success: bool
    status: SolutionResult
    cost: float
    solve_time: float  # wall time [s] of the solver call


def make_nlp_solver(name: str, max_iterations: int, degrees_of_freedom: int = 0):
    """A Drake NLP solver and its options, by name ("ipopt" or "snopt").

    Args:
        degrees_of_freedom: The free inputs N·m of the trajectory program,
            which IPOPT's quasi-Newton memory must cover.
    """
    options = SolverOptions()
    if name == "ipopt":
        solver = IpoptSolver()
        for key, value in _ipopt_options(max_iterations, degrees_of_freedom).items():
            options.SetOption(solver.id(), key, value)
    elif name == "snopt":
        solver = SnoptSolver()
        options.SetOption(solver.id(), "Major iterations limit", int(max_iterations))
        options.SetOption(solver.id(), "Major feasibility tolerance", 1e-9)
    else:
        raise ValueError(f"solver={name!r} is unknown; choose one of {NLP_SOLVERS}")
    if not solver.available():
        raise ValueError(f"solver={name!r} is not available in this Drake build")
    return solver, options


def _ipopt_options(max_iterations, degrees_of_freedom):
    # Drake gives IPOPT no Hessian, so it runs limited-memory BFGS. Its default
    # memory of 6 pairs cannot represent the curvature of N·m = 20 free inputs
    # under Q_f = 1e5·I: it stalls at a dual infeasibility near 1e-3 and hits
    # max_iter (8 of 10 paper samples failed). A memory of at least N·m solves
    # every sample. The SPRAL settings (Drake's only linear solver) and tol
    # 1e-7 only make it faster: ~44 ms per sample against SNOPT's ~53 ms, the
    # inputs within 1e-5 of a tol-1e-10 solve.
    return {
        "print_level": 0,
        "max_iter": int(max_iterations),
        "limited_memory_max_history": max(30, int(degrees_of_freedom)),
        "spral_scaling": "none",
        "spral_nemin": 8,
        "tol": 1e-7,
    }


def make_qp_solver(name: str, max_iterations: int):
    """A Drake QP solver and its options, by name ("osqp" or "clarabel")."""
    options = SolverOptions()
    if name == "osqp":
        solver = OsqpSolver()
        # Q_f = 1e5 I makes OSQP's default 1e-3 tolerances visibly inexact.
        for key in ("eps_abs", "eps_rel"):
            options.SetOption(solver.id(), key, 1e-8)
        options.SetOption(solver.id(), "max_iter", int(max_iterations))
        options.SetOption(solver.id(), "polishing", 1)
    elif name == "clarabel":
        solver = ClarabelSolver()
        options.SetOption(solver.id(), "max_iter", int(max_iterations))
    else:
        raise ValueError(f"solver={name!r} is unknown; choose one of {QP_SOLVERS}")
    if not solver.available():
        raise ValueError(f"solver={name!r} is not available in this Drake build")
    return solver, options


class _TrajectoryProgramBase:
    """Variables, box bounds and the tracking cost
    Σ ||x_i − x^r_i||²_Q + ||u_i − u^r_i||²_R + ||x_N − x^r_N||²_{Q_f}."""

    def __init__(self, model, horizon, Q, R, Qf):
        self.model = model
        self.horizon = N = int(horizon)
        n, m = model.num_states, model.num_inputs
        self._n, self._m = n, m
        self.prog = prog = MathematicalProgram()
        self.x = prog.NewContinuousVariables(N + 1, n, "x")
        self.u = prog.NewContinuousVariables(N, m, "u")
        self._vars = np.concatenate([self.x.ravel(), self.u.ravel()])
        self._nx = (N + 1) * n
        self._jac_rows, self._jac_cols = self._jacobian_pattern()
        inf = np.full(n, np.inf)
        self.state_bounds = [
            prog.AddBoundingBoxConstraint(-inf, inf, self.x[i]) for i in range(N + 1)
        ]
        infu = np.full(m, np.inf)
        self.input_bounds = [
            prog.AddBoundingBoxConstraint(-infu, infu, self.u[i]) for i in range(N)
        ]
        # ||z − r||²_W = zᵀWz − 2(Wr)ᵀz + rᵀWr: fixed quadratic costs, one per
        # knot (sparse for the QP solvers, small gradients for the NLP ones),
        # and one linear cost that carries the reference, so a new reference
        # is a single coefficient update.
        state_weights = [np.asarray(Q, float)] * N + [np.asarray(Qf, float)]
        self._state_weights = np.array(state_weights)
        self._input_weight = np.asarray(R, float)
        for i, W in enumerate(state_weights):
            prog.AddQuadraticCost(2.0 * W, np.zeros(n), 0.0, self.x[i], is_convex=True)
        for i in range(N):
            prog.AddQuadraticCost(
                2.0 * self._input_weight, np.zeros(m), 0.0, self.u[i], is_convex=True
            )
        self.reference_cost = prog.AddLinearCost(
            np.zeros(self._vars.size), 0.0, self._vars
        )

    def set_state_bounds(self, i, lower, upper):
        """Box bounds on x_i."""
        self.state_bounds[i].evaluator().set_bounds(lower, upper)

    def set_input_bounds(self, i, lower, upper):
        """Box bounds on u_i."""
        self.input_bounds[i].evaluator().set_bounds(lower, upper)

    def set_reference(self, state_reference, input_reference):
        """The tracked trajectory: x^r (N+1, n) and u^r (N, m)."""
        xr = np.asarray(state_reference, float)
        ur = np.asarray(input_reference, float)
        Wx = np.einsum("kij,kj->ki", self._state_weights, xr)
        Wu = ur @ self._input_weight.T
        constant = float(np.sum(Wx * xr) + np.sum(Wu * ur))
        self.reference_cost.evaluator().UpdateCoefficients(
            -2.0 * np.concatenate([Wx.ravel(), Wu.ravel()]), constant
        )

    def _solve_once(self, solver, options, guess) -> TrajectorySolution:
        start = time.perf_counter()
        result = solver.Solve(self.prog, guess, options)
        elapsed = time.perf_counter() - start
        z = result.GetSolution(self._vars)
        X, U = self._unpack(z)
        return TrajectorySolution(
            states=X.copy(),
            inputs=U.copy(),
            success=bool(result.is_success()) and bool(np.all(np.isfinite(z))),
            status=result.get_solution_result(),
            cost=float(result.get_optimal_cost()),
            solve_time=elapsed,
        )

    def _unpack(self, z):
        N, n, m = self.horizon, self._n, self._m
        return z[: self._nx].reshape(N + 1, n), z[self._nx :].reshape(N, m)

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

    def _dynamics_jacobian(self, A, B):
        J = np.zeros((self.horizon * self._n, self._vars.size))
        J[self._jac_rows, self._jac_cols] = self._jacobian_values(A, B)
        return J


class TrajectoryProgram(_TrajectoryProgramBase):
    """The NLP: the tracking cost subject to x_{i+1} = f̄(x_i, u_i) exactly and
    box bounds on every x_i and u_i.

    Args:
        model: A :class:`ControlAffineModel`.
        horizon: N.
        Q: Stage state weight (n x n).
        R: Stage input weight (m x m).
        Qf: Terminal weight (n x n); zeros for none.
        solver: "snopt" or "ipopt".
        max_iterations: Solver iteration limit.
    """

    def __init__(self, model, horizon, Q, R, Qf, solver="snopt", max_iterations=200):
        super().__init__(model, horizon, Q, R, Qf)
        self._solver, self._options = make_nlp_solver(
            solver, max_iterations, self.horizon * self._m
        )
        N, n = self.horizon, self._n
        self._identity = np.eye(self._vars.size)
        self.dynamics = self.prog.AddConstraint(
            self._dynamics_residual,
            lb=np.zeros(N * n),
            ub=np.zeros(N * n),
            vars=self._vars,
            description="nominal_dynamics",
        )
        self.dynamics.evaluator().SetGradientSparsityPattern(
            list(zip(self._jac_rows.tolist(), self._jac_cols.tolist()))
        )

    def solve(self, states_guess, inputs_guess) -> TrajectorySolution:
        """Solves from the initial guess (x (N+1, n), u (N, m))."""
        guess = np.concatenate([np.ravel(states_guess), np.ravel(inputs_guess)])
        return self._solve_once(self._solver, self._options, guess)

    def _dynamics_residual(self, z):
        if z.dtype != object:
            X, U = self._unpack(z)
            return (X[1:] - self.model.nominal_dynamics_batch(X[:-1], U)).ravel()
        values = ExtractValue(z).ravel()
        X, U = self._unpack(values)
        residual = (X[1:] - self.model.nominal_dynamics_batch(X[:-1], U)).ravel()
        A, B = self.model.nominal_jacobians_batch(X[:-1], U)
        J = self._dynamics_jacobian(A, B)
        gradient = ExtractGradient(z)
        # Drake's NLP wrappers seed the variables with the identity; skip the
        # (costly, dense) chain rule in that case.
        if gradient.shape != self._identity.shape or not np.array_equal(
            gradient, self._identity
        ):
            J = J @ gradient
        return InitializeAutoDiff(residual, J)


class LinearizedTrajectoryProgram(_TrajectoryProgramBase):
    """The real-time QP: the tracking cost subject to the dynamics linearized
    about a trajectory (x̄, ū),
    x_{i+1} = A_i x_i + B_i u_i + c_i, c_i = f̄(x̄_i, ū_i) − A_i x̄_i − B_i ū_i,
    and the same box bounds.

    :meth:`solve` linearizes about the initial guess and solves one QP (a
    real-time iteration); with ``iterations`` = k > 1 it re-linearizes about
    each QP solution (sequential quadratic programming with the cost's exact
    Hessian and the constraints' exact Jacobians: its fixed point is a KKT
    point of the NLP). With ``tolerance`` > 0 it stops as soon as a step
    changes no variable by more than ``tolerance``; with k large, that is an
    exact NLP solve.

    Args:
        model, horizon, Q, R, Qf: As for :class:`TrajectoryProgram`.
        solver: "osqp" or "clarabel".
        max_iterations: QP solver iteration limit.
        iterations: k, the most QPs per solve.
        tolerance: Convergence threshold on the step (0: always k QPs).
    """

    def __init__(
        self,
        model,
        horizon,
        Q,
        R,
        Qf,
        solver="osqp",
        max_iterations=4000,
        iterations=1,
        tolerance=0.0,
    ):
        super().__init__(model, horizon, Q, R, Qf)
        self._solver, self._options = make_qp_solver(solver, max_iterations)
        self.iterations = int(iterations)
        self.tolerance = float(tolerance)
        N, n, m = self.horizon, self._n, self._m
        A = np.broadcast_to(np.eye(n), (N, n, n))
        B = np.zeros((N, n, m))
        self.dynamics = self.prog.AddLinearEqualityConstraint(
            self._dynamics_jacobian(A, B), np.zeros(N * n), self._vars
        )

    def linearize(self, states, inputs):
        """Sets the dynamics' linearization about x̄ (N+1, n), ū (N, m)."""
        X, U = np.asarray(states), np.asarray(inputs)
        A, B = self.model.nominal_jacobians_batch(X[:-1], U)
        c = (
            self.model.nominal_dynamics_batch(X[:-1], U)
            - np.einsum("kij,kj->ki", A, X[:-1])
            - np.einsum("kij,kj->ki", B, U)
        )
        self.dynamics.evaluator().UpdateCoefficients(
            self._dynamics_jacobian(A, B), c.ravel()
        )

    def solve(self, states_guess, inputs_guess) -> TrajectorySolution:
        """k real-time iterations from the guess (x (N+1, n), u (N, m))."""
        X, U = np.asarray(states_guess, float), np.asarray(inputs_guess, float)
        total = 0.0
        for _ in range(self.iterations):
            self.linearize(X, U)
            guess = np.concatenate([X.ravel(), U.ravel()])
            solution = self._solve_once(self._solver, self._options, guess)
            total += solution.solve_time
            if not solution.success:
                break
            step = max(
                np.max(np.abs(solution.states - X)), np.max(np.abs(solution.inputs - U))
            )
            X, U = solution.states, solution.inputs
            if step <= self.tolerance:
                break
        solution.solve_time = total
        return solution


def make_trajectory_program(
    model, horizon, Q, R, Qf, solver, max_iterations, iterations=1, tolerance=0.0
):
    """An NLP program for "snopt"/"ipopt", a linearized one for "osqp"/"clarabel"."""
    if solver in QP_SOLVERS:
        return LinearizedTrajectoryProgram(
            model, horizon, Q, R, Qf, solver, max_iterations, iterations, tolerance
        )
    return TrajectoryProgram(model, horizon, Q, R, Qf, solver, max_iterations)
