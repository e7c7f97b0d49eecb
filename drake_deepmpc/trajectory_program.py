"""Trajectory-optimization `MathematicalProgram`s over the nominal dynamics.

Shared by the reference governor (eq. 8) and the tracking MPC (eqs. 9–13):
decision variables x_0..x_N and u_0..u_{N-1}, box bounds on each knot and a
tracking cost, plus the dynamics x_{i+1} = f̄(x_i, u_i), either

- exactly (:class:`TrajectoryProgram`, an NLP for SNOPT or IPOPT): one
  vectorized constraint (one per knot for a long horizon) with analytic (or
  model autodiff) Jacobians and a declared sparsity pattern; or
- linearized (:class:`LinearizedTrajectoryProgram`, a sparse QP for OSQP or
  Clarabel): x_{i+1} = A_i x_i + B_i u_i + c_i about a given trajectory, one
  QP per real-time iteration, k iterations for sequential quadratic
  programming.

Each program is built once; later solves change only bounds, coefficients and
the initial guess.
"""

from __future__ import annotations

import math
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

from drake_deepmpc.numerics import all_finite

NLP_SOLVERS = ("snopt", "ipopt")
QP_SOLVERS = ("osqp", "clarabel")
#: SQP with the exact Hessian of the Lagrangian (on Clarabel): the exact NLP.
EXACT_SOLVERS = ("sqp",)
#: The QP solver under "sqp".
EXACT_SQP_QP_SOLVER = "clarabel"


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
    # An NLP: its solver's success. The SQP: it stopped on its step
    # tolerance, not on its QP limit (never with tolerance 0).
    converged: bool = False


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


def make_qp_solver(name: str, max_iterations: int, tolerance=None):
    """A Drake QP solver and its options, by name ("osqp" or "clarabel");
    ``tolerance`` tightens its optimality and feasibility tolerances (None:
    1e-8 for OSQP, Clarabel's defaults)."""
    options = SolverOptions()
    if name == "osqp":
        solver = OsqpSolver()
        # Q_f = 1e5 I makes OSQP's default 1e-3 tolerances visibly inexact.
        for key in ("eps_abs", "eps_rel"):
            options.SetOption(solver.id(), key, tolerance or 1e-8)
        options.SetOption(solver.id(), "max_iter", int(max_iterations))
        options.SetOption(solver.id(), "polishing", 1)
    elif name == "clarabel":
        solver = ClarabelSolver()
        options.SetOption(solver.id(), "max_iter", int(max_iterations))
        if tolerance is not None:
            for key in ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio"):
                options.SetOption(solver.id(), key, float(tolerance))
    else:
        raise ValueError(f"solver={name!r} is unknown; choose one of {QP_SOLVERS}")
    if not solver.available():
        raise ValueError(f"solver={name!r} is not available in this Drake build")
    return solver, options


class _TrajectoryProgramBase:
    """Variables, box bounds and the tracking cost
    Σ ||x_i − x^r_i||²_Q + ||u_i − u^r_i||²_R + ||x_N − x^r_N||²_{Q_f}."""

    def __init__(self, model, horizon, Q, R, Qf, one_tracking_cost=False):
        self.model = model
        self.horizon = N = int(horizon)
        n, m = model.num_states, model.num_inputs
        self._n, self._m = n, m
        self._prog = prog = MathematicalProgram()
        self.x = prog.NewContinuousVariables(N + 1, n, "x")
        self.u = prog.NewContinuousVariables(N, m, "u")
        self._vars = np.concatenate([self.x.ravel(), self.u.ravel()])
        self._nx = (N + 1) * n
        # What the setters put in the program, in flat arrays over z = (x, u)
        # with per-knot views: the condensed fast path of
        # LinearizedTrajectoryProgram reads these, never a binding.
        self._lower = np.full(self._vars.size, -np.inf)
        self._upper = np.full(self._vars.size, np.inf)
        self._state_lower = self._lower[: self._nx].reshape(N + 1, n)
        self._state_upper = self._upper[: self._nx].reshape(N + 1, n)
        self._input_lower = self._lower[self._nx :].reshape(N, m)
        self._input_upper = self._upper[self._nx :].reshape(N, m)
        self._state_reference = np.zeros((N + 1, n))
        self._input_reference = np.zeros((N, m))
        # The reference's linear cost, (gradient, constant), or None until
        # something other than the condensed QP (which uses the reference
        # itself) asks for it.
        self._reference_terms = (np.zeros(self._nx + N * m), 0.0)
        self._x0_pinned, self._bounded_states = False, set()
        # The setters write the flat arrays above; the program's bindings are
        # brought up to date only when a Drake solver runs or someone reads
        # them (:meth:`_sync`), so that a condensed solve pays for no update
        # it never reads. ``_exposed``: someone read ``prog`` or a binding,
        # may hold it and may have added to the program; from then on every
        # setter updates the bindings at once.
        self._bounds_stale = self._reference_stale = self._exposed = False
        # The box bounds on every x_i and u_i, one binding (so that a solve's
        # check of the program's bindings stays short).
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

    def _sync(self):
        if self._bounds_stale:
            self._bounds.evaluator().set_bounds(self._lower, self._upper)
            self._bounds_stale = False
        if self._reference_stale:
            self._reference_cost.evaluator().UpdateCoefficients(
                *self._reference_linear_cost()
            )
            self._reference_stale = False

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
        """Box bounds on x_i."""
        self._state_lower[i], self._state_upper[i] = lower, upper
        self._bounds_stale = True
        if self._exposed:
            self._sync()
        # Whether the bounds leave a condensable QP: x_0 pinned to finite
        # values and no x_i, i >= 1, bounded (see LinearizedTrajectoryProgram).
        if i == 0:
            # The MPC pins x_0 with one array as both bounds: no comparison.
            x0 = self._state_lower[0]
            self._x0_pinned = all_finite(x0) and (
                lower is upper or bool((x0 == self._state_upper[0]).all())
            )
        elif (
            np.isfinite(self._state_lower[i]).any()
            or np.isfinite(self._state_upper[i]).any()
        ):
            self._bounded_states.add(i)
        else:
            self._bounded_states.discard(i)

    def set_input_bounds(self, i, lower, upper):
        """Box bounds on u_i."""
        self._input_lower[i], self._input_upper[i] = lower, upper
        self._bounds_stale = True
        if self._exposed:
            self._sync()

    def clip_to_bounds(self, solution: TrajectorySolution) -> TrajectorySolution:
        """``solution`` with every x_i and u_i clipped into the box bounds the
        setters put: away from them only by a solver's constraint tolerance."""
        z = np.concatenate([solution.states.ravel(), solution.inputs.ravel()])
        X, U = self._unpack(np.minimum(np.maximum(z, self._lower), self._upper))
        solution.states, solution.inputs = X, U
        return solution

    def set_reference(self, state_reference, input_reference):
        """The tracked trajectory: x^r (N+1, n) and u^r (N, m)."""
        self._state_reference = np.array(state_reference, float)
        self._input_reference = np.array(input_reference, float)
        self._reference_terms = None
        self._reference_stale = True
        if self._exposed:
            self._sync()

    def _reference_linear_cost(self):
        """(gradient, constant) of the cost's reference terms."""
        if self._reference_terms is None:
            xr, ur = self._state_reference, self._input_reference
            Wx = np.matmul(self._state_weights, xr[:, :, None])[:, :, 0]
            Wu = ur @ self._input_weight.T
            constant = float(np.vdot(Wx, xr) + np.vdot(Wu, ur))
            gradient = -2.0 * np.concatenate([Wx.ravel(), Wu.ravel()])
            self._reference_terms = (gradient, constant)
        return self._reference_terms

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


def _jacobian_pattern(N, n, m):
    """(rows, cols) of the nonzeros of x_{i+1} − f̄(x_i, u_i), i < N, over
    z = (x_0..x_N, u_0..u_{N−1}): residual block i has them in x_{i+1} (the
    identity), x_i (−A_i, dense) and u_i (−B_i, dense)."""
    nx = (N + 1) * n
    rows, cols = [], []
    for i in range(N):
        r = i * n + np.arange(n)
        xi = i * n + np.arange(n)
        ui = nx + i * m + np.arange(m)
        rows.append(r)
        cols.append(xi + n)
        rr, cc = np.meshgrid(r, xi, indexing="ij")
        rows.append(rr.ravel())
        cols.append(cc.ravel())
        rr, cc = np.meshgrid(r, ui, indexing="ij")
        rows.append(rr.ravel())
        cols.append(cc.ravel())
    return np.concatenate(rows), np.concatenate(cols)


def _dynamics_jacobian(A, B, rows, cols, size):
    """The Jacobian of x_{i+1} − (A_i x_i + B_i u_i) over z = (x, u), dense,
    its nonzeros at (``rows``, ``cols``) (:func:`_jacobian_pattern`)."""
    N, n = A.shape[:2]
    J = np.zeros((N * n, size))
    J[rows, cols] = np.concatenate(
        [np.ones((N, n)), -A.reshape(N, -1), -B.reshape(N, -1)], axis=1
    ).ravel()
    return J


class _DynamicsResidual:
    """x_{i+1} − f̄(x_i, u_i), i < N, as a function of z = (x, u), with its
    Jacobian when Drake evaluates it on autodiff scalars.

    It holds the model and the layout, never the program: the program's
    constraint holds it, and a reference back would close a cycle through
    C++ that Python's garbage collector cannot see, so that no program
    would ever be freed.
    """

    def __init__(self, model, horizon):
        self.model = model
        n, m = model.num_states, model.num_inputs
        self._horizon, self._n = horizon, n
        self._nx = (horizon + 1) * n
        self._rows, self._cols = _jacobian_pattern(horizon, n, m)
        self._identity = np.eye(self._nx + horizon * m)

    def add_to(self, prog, variables, description):
        """Adds x_{i+1} = f̄(x_i, u_i) on ``variables`` = (x.., u..) to
        ``prog``, with its sparsity; returns the binding."""
        size = self._horizon * self._n
        binding = prog.AddConstraint(
            self,
            lb=np.zeros(size),
            ub=np.zeros(size),
            vars=variables,
            description=description,
        )
        binding.evaluator().SetGradientSparsityPattern(
            list(zip(self._rows.tolist(), self._cols.tolist()))
        )
        return binding

    def _unpack(self, z):
        return z[: self._nx].reshape(-1, self._n), z[self._nx :].reshape(
            self._horizon, -1
        )

    def __call__(self, z):
        if z.dtype != object:
            X, U = self._unpack(z)
            return (X[1:] - self.model.nominal_dynamics_batch(X[:-1], U)).ravel()
        values = ExtractValue(z).ravel()
        X, U = self._unpack(values)
        F, A, B = self.model.nominal_linearization_batch(X[:-1], U)
        residual = (X[1:] - F).ravel()
        J = _dynamics_jacobian(A, B, self._rows, self._cols, self._identity.shape[0])
        gradient = ExtractGradient(z)
        # Drake's NLP wrappers seed the variables with the identity; skip the
        # (costly, dense) chain rule in that case.
        if gradient.shape != self._identity.shape or not np.array_equal(
            gradient, self._identity
        ):
            J = J @ gradient
        return InitializeAutoDiff(residual, J)


class TrajectoryProgram(_TrajectoryProgramBase):
    """The NLP: the tracking cost subject to x_{i+1} = f̄(x_i, u_i) exactly and
    box bounds on every x_i and u_i. ``dynamics`` is a tuple of the
    constraints' bindings: one on all of z below a horizon of 40, one per
    knot (on x_i, x_{i+1}, u_i) from there on.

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
        N = self.horizon
        if N < _KNOT_CONSTRAINT_HORIZON:
            whole = _DynamicsResidual(model, N)
            self.dynamics = (whole.add_to(self._prog, self._vars, "nominal_dynamics"),)
        else:
            # Drake's NLP solvers seed each binding's variables with an
            # identity gradient: on all of z that is a dense N·n × |z|
            # gradient per evaluation (MBs at N_ref = 100, which the
            # allocator keeps), per knot an n × (2n+m) one.
            knot = _DynamicsResidual(model, 1)
            self.dynamics = tuple(
                knot.add_to(
                    self._prog,
                    np.concatenate([self.x[i], self.x[i + 1], self.u[i]]),
                    f"nominal_dynamics_{i}",
                )
                for i in range(N)
            )

    def solve(self, states_guess, inputs_guess, rollout=False) -> TrajectorySolution:
        """Solves from the initial guess (x (N+1, n), u (N, m)); ``rollout``
        is :class:`LinearizedTrajectoryProgram`'s hint, of no use here."""
        guess = np.concatenate([np.ravel(states_guess), np.ravel(inputs_guess)])
        return self._solve_once(self._solver, self._options, guess)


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

    With ``exact_hessian`` (the exact SQP) the QPs also carry the dynamics'
    curvature, so the SQP converges quadratically instead of linearly. The
    Lagrangian is L = J − Σ_i λ_iᵀ (x_{i+1} − f̄(x_i, u_i)) (λ in Drake's sign
    convention: ∇J = ∇cᵀλ at a solution) and its Hessian adds
    D_i = Σ_k λ_{i,k} ∇²f̄_k(x̄_i, ū_i) (:meth:`ControlAffineModel.
    nominal_hessians_batch`) on z_i = (x_i, u_i). Each knot gets one more
    quadratic cost on (x_i, u_i, x_{i+1}) (:attr:`curvature_costs`),

        ½ (z_i − z̄_i)ᵀ D_i (z_i − z̄_i) + ½ ρ ||x_{i+1} − A_i x_i − B_i u_i − c_i||²,

    whose second term is zero, with zero gradient, wherever the QP's
    linearized dynamics hold: it changes neither the QP's solution nor its
    multipliers, only makes its Hessian positive definite (at a strict local
    minimum, the Lagrangian's Hessian is positive definite on the
    constraints' null space, so a large enough ρ convexifies it; Finsler's
    lemma). The D_i are indefinite, so a single curvature cost is not convex:
    the program's whole Hessian is, and each solve checks it (a Cholesky
    factorization, dense for a short horizon and stage by stage for a long
    one; ρ is raised fourfold, up to 8 times, while it fails) before
    telling Drake's per-cost check so (``is_convex=True``). Should that fail,
    the D_i are clipped to their positive semidefinite parts (which loses
    the quadratic convergence, not the fixed point). The cost's own Hessian is
    never changed.

    The first QP takes λ from the guess (the adjoint recursion
    λ_{N−1} = ∇_{x_N}J, λ_{i−1} = ∇_{x_i}J + A_iᵀλ_i: exact where the guess's
    inputs are optimal and no state bound is active), each later one the
    previous QP's duals of the linearized dynamics.

    Condensed (see :meth:`solve`), the exact SQP's QP is the same problem on
    the linearized dynamics' solution set, where the ρ term vanishes: its
    Hessian in the inputs, the tracking cost's plus Σ_i T_iᵀ D_i T_i
    (T_i = ∂(x_i, u_i)/∂u), must be positive definite by itself, as it is near
    a strict local minimum (the same second-order condition). Where its
    Cholesky factorization fails, that QP is solved in full, with ρ and the
    clipping above. The condensed QP's λ are the adjoint recursion on its own
    gradient at its solution, the curvature's included (the QP's duals: no
    bound constrains x_1..x_N).

    Args:
        model, horizon, Q, R, Qf: As for :class:`TrajectoryProgram`.
        solver: "osqp" or "clarabel".
        max_iterations: QP solver iteration limit.
        iterations: k, the most QPs per solve.
        tolerance: Convergence threshold on the step (0: always k QPs).
        exact_hessian: Add the dynamics' curvature (the exact SQP).
        qp_tolerance: The QP solver's tolerances (see :func:`make_qp_solver`).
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
        exact_hessian=False,
        qp_tolerance=None,
    ):
        super().__init__(model, horizon, Q, R, Qf, one_tracking_cost=True)
        self._solver, self._options = make_qp_solver(
            solver, max_iterations, qp_tolerance
        )
        self._jac_rows, self._jac_cols = _jacobian_pattern(
            self.horizon, self._n, self._m
        )
        self.iterations = int(iterations)
        self.tolerance = float(tolerance)
        self.exact_hessian = bool(exact_hessian)
        N, n, m = self.horizon, self._n, self._m
        A = np.broadcast_to(np.eye(n), (N, n, n))
        B = np.zeros((N, n, m))
        self.dynamics = self._prog.AddLinearEqualityConstraint(
            self._dynamics_jacobian(A, B), np.zeros(N * n), self._vars
        )
        self._linearization = (A, B, np.zeros((N, n)))
        #: The dynamics' curvature, one cost per knot on (x_i, u_i, x_{i+1})
        #: (exact Hessian mode only; zero until :meth:`set_curvature`).
        self.curvature_costs = []
        if self.exact_hessian:
            d = 2 * n + m
            self.curvature_costs = [
                self._prog.AddQuadraticCost(
                    np.zeros((d, d)),
                    np.zeros(d),
                    0.0,
                    np.concatenate([self.x[i], self.u[i], self.x[i + 1]]),
                    is_convex=True,
                )
                for i in range(N)
            ]
            self._blocks = np.array(
                [
                    np.concatenate(
                        [
                            i * n + np.arange(n),
                            self._nx + i * m + np.arange(m),
                            (i + 1) * n + np.arange(n),
                        ]
                    )
                    for i in range(N)
                ]
            )
            # Flat indices of each block's entries in the (z, z) Hessian.
            size = self._vars.size
            self._block_entries = (
                self._blocks[:, :, None] * size + self._blocks[:, None, :]
            ).ravel()
            self._curvature = None  # (blocks, linear, constants) of the costs
            self.penalty = np.nan  # ρ of the last set_curvature
            self._condensed_terms = None  # (A, D, X̄, Ū) of the last condensed QP
        #: Whether the exact SQP's last full QP clipped its curvature.
        self.clipped = False
        #: Solve by condensing when the program is still the package's own
        #: (see :meth:`solve`); False always solves the full program.
        self.condensed = True
        #: "condensed" or "full": how the last QP was solved.
        self.last_path = None
        self._counts = self._program_counts()
        # Column layout of the condensed sensitivities G[i] (x_{i+1}): the
        # free response to δx_0 and the defects first, then u_0..u_{N-1}.
        self._sens = np.zeros((N, n, 1 + N * m))
        # G[i] = A_i G[i−1] in the input columns where G[i−1] is not zero,
        # those of u_0..u_{i−1} (B_i, in the next ones, stays); the free
        # response, column 0, is zero for a rollout and has its own recursion.
        self._sens_steps = [
            (self._sens[i - 1, :, 1 : 1 + i * m], self._sens[i, :, 1 : 1 + i * m])
            for i in range(1, N)
        ]
        # The flat positions in G of each B_i (the columns of u_i in G[i]):
        # one flat assignment costs a fraction of the 4-d fancy index's.
        positions = np.arange(self._sens.size).reshape(self._sens.shape)
        blocks = positions[:, :, 1:].reshape(N, n, N, m)
        self._b_positions = blocks[np.arange(N), :, np.arange(N), :].ravel()
        # The errors (x − x^r, u − u^r) of the cost, in one flat buffer.
        self._errors = np.empty(self._vars.size)
        self._state_errors = self._errors[: self._nx].reshape(N + 1, n)
        self._input_errors = self._errors[self._nx :].reshape(N, m)
        self._state_weights_1 = np.ascontiguousarray(self._state_weights[1:])
        self._input_hessian = np.kron(np.eye(N), 2.0 * self._input_weight)
        # The exact SQP's stage variables w_i = (x_i, u_i) as functions of the
        # condensed QP's v: δw_i = T_i v + t_i, T_i = [Γ_i; E_i] (Γ_0 = 0: x_0
        # is pinned; E_i picks v_i).
        self._stage_map = np.zeros((N, n + m, N * m))
        for i in range(N):
            self._stage_map[i, n:, i * m : (i + 1) * m] = np.eye(m)

    def linearize(self, states, inputs):
        """Sets the dynamics' linearization about x̄ (N+1, n), ū (N, m)."""
        X, U = np.asarray(states), np.asarray(inputs)
        F, A, B = self.model.nominal_linearization_batch(X[:-1], U)
        c = F - np.einsum("kij,kj->ki", A, X[:-1]) - np.einsum("kij,kj->ki", B, U)
        self._linearization = (A, B, c)
        self.dynamics.evaluator().UpdateCoefficients(
            self._dynamics_jacobian(A, B), c.ravel()
        )

    def adjoint_multipliers(self, states):
        """λ (N, n) that make the Lagrangian stationary in x_1..x_N at x̄
        (N+1, n), with the A_i of the last :meth:`linearize`."""
        gradient = self._state_gradient(np.asarray(states, dtype=float))
        return self._adjoint(self._linearization[0], gradient)

    def set_curvature(self, states, inputs, multipliers):
        """Sets the curvature costs for the Lagrangian's Hessian about (x̄, ū)
        (the last :meth:`linearize`) with multipliers λ (N, n)."""
        self._set_curvature(states, inputs, multipliers, self._pins(), None)

    def _set_curvature(self, states, inputs, multipliers, pins, start):
        N, n = self.horizon, self._n
        X, U = np.asarray(states), np.asarray(inputs)
        A, B, c = self._linearization
        D = self._embed(self.model.nominal_hessians_batch(X[:-1], U, multipliers))
        # M_i w_i = x_{i+1} − A_i x_i − B_i u_i on w_i = (x_i, u_i, x_{i+1}).
        M = np.concatenate([-A, -B, np.broadcast_to(np.eye(n), (N, n, n))], axis=2)
        # ½ρ||M_i w_i − c_i||², plus ½ρ||z − z_pin||² on the variables whose
        # bounds pin them (x_0 in the MPC): zero, with zero gradient, where
        # feasible; the Hessian need be positive definite along the others.
        pin_diagonal, pin_values = pins
        penalty = np.einsum("kri,krj->kij", M, M) + pin_diagonal
        penalty_linear = -np.einsum("kri,kr->ki", M, c) - pin_values
        penalty_constant = 0.5 * (
            np.einsum("kr,kr->k", c, c)
            + np.einsum("kii,ki->k", pin_diagonal, pin_values**2)
        )
        rho = start or max(1.0, 0.1 * float(np.max(np.abs(D))))
        self.clipped = False
        for _ in range(8):
            if self._is_positive_definite(D + rho * penalty):
                break
            rho *= 4.0
        else:
            # λ far from the solution's: the Hessian is indefinite on the
            # constraints' null space too. Clip D_i; the cost's Hessian keeps
            # the sum convex without ρ, which only worsens the conditioning.
            values, vectors = np.linalg.eigh(D)
            D = np.einsum("kij,kj,klj->kil", vectors, np.maximum(values, 0), vectors)
            self.clipped = True
            rho = 0.0
        self.penalty = float(rho)
        blocks = D + rho * penalty
        W = self._block_values(X, U)
        DW = np.einsum("kij,kj->ki", D, W)
        linear = rho * penalty_linear - DW
        constants = 0.5 * np.sum(DW * W, axis=1) + rho * penalty_constant
        self._curvature = (blocks, linear, constants)
        for cost, K, b, k in zip(self.curvature_costs, blocks, linear, constants):
            # Not convex alone (D_i is indefinite); the program's Hessian is.
            cost.evaluator().UpdateCoefficients(K, b, k, is_convex=True)

    def _block_values(self, X, U):
        return np.concatenate([X[:-1], U, X[1:]], axis=1)

    def _pins(self):
        """The variables the bounds pin (lower = upper), split into the blocks
        (x_i, u_i, x_{i+1}), each variable in one block only (x_N in the
        last): a (N, d, d) diagonal of ones and the (N, d) pinned values."""
        N, n, m = self.horizon, self._n, self._m
        pinned = self._lower == self._upper
        values = np.where(pinned, self._lower, 0.0)
        blocks = []
        for v in (pinned.astype(float), values):
            out = np.zeros((N, 2 * n + m))
            out[:, :n] = v[: N * n].reshape(N, n)
            out[:, n : n + m] = v[self._nx :].reshape(N, m)
            out[-1, n + m :] = v[N * n : self._nx]
            blocks.append(out)
        return np.einsum("ki,ij->kij", blocks[0], np.eye(2 * n + m)), blocks[1]

    def _embed(self, D):
        n = self._n
        out = np.zeros((self.horizon, 2 * n + self._m, 2 * n + self._m))
        out[:, : D.shape[1], : D.shape[2]] = D
        return out

    def _is_positive_definite(self, blocks):
        """Whether the program's Hessian, the cost's plus the curvature
        ``blocks``, is positive definite, by a Cholesky factorization: of the
        dense Hessian for a short horizon; stage by stage for a long one,
        where the dense one's O((N·(n+m))³) would dominate the sample."""
        if self.horizon < _STAGEWISE_HORIZON:
            return self._dense_positive_definite(blocks)
        return self._stagewise_positive_definite(blocks)

    def _dense_positive_definite(self, blocks):
        size = self._vars.size
        H = self._tracking_hessian + np.bincount(
            self._block_entries, weights=blocks.ravel(), minlength=size * size
        ).reshape(size, size)
        return _cholesky(H) is not None

    def _stagewise_positive_definite(self, blocks):
        # Ordered by stage, (x_0, u_0), (x_1, u_1), …, x_N, the Hessian is
        # block tridiagonal: block i couples stage i only with x_{i+1}. Its
        # block Cholesky factorization carries into x_{i+1} the Schur
        # complement of stage i, O(N·(n+m)³) in all.
        n, d = self._n, self._n + self._m
        W, R = 2.0 * self._state_weights, 2.0 * self._input_weight
        carry = np.zeros((n, n))
        for i, block in enumerate(blocks):
            S = block[:d, :d].copy()
            S[:n, :n] += W[i] + carry
            S[n:, n:] += R
            L = _cholesky(S)
            if L is None:
                return False
            E = np.linalg.solve(L, block[:d, d:])  # L⁻¹ O_iᵀ, O_i = block[d:, :d]
            carry = block[d:, d:] - E.T @ E
        return _cholesky(W[-1] + carry) is not None

    def solve(self, states_guess, inputs_guess, rollout=False) -> TrajectorySolution:
        """k (S)QP iterations from the guess (x (N+1, n), u (N, m)).

        While the program holds only what this class put in it (the counts
        of variables, costs and constraints are those at construction), x_0
        is fixed and no x_i, i >= 1, is bounded, each QP is condensed: x is
        eliminated by the linearized dynamics, x = x̂ + Γ (u − ū), leaving a
        dense strictly convex QP in the N·m inputs with box bounds only,
        solved exactly by a primal-dual active-set method (its KKT
        conditions hold to rounding). The states are the linearized rollout
        of the inputs; ``cost`` is the program's cost there. Otherwise (or if
        the active-set method does not settle) the full program is solved by
        the Drake solver. The fast path reads the data the setters
        (:meth:`set_state_bounds`, :meth:`set_input_bounds`,
        :meth:`set_reference`) stored: change the package's own bindings
        through them, or set ``condensed`` = False. A condensed solve leaves
        the ``dynamics`` binding's coefficients as they were (the full solve
        and :meth:`linearize` set them), and so the exact SQP's curvature
        costs; ``last_path`` says which ran (the last QP's path).

        ``rollout`` says that the guess's states are the nominal rollout of
        its inputs from x_0, x_{i+1} = f̄(x_i, u_i) (as the MPC's shifted
        guess, ``model.nominal_rollout``, is): the first condensed QP then
        takes only the Jacobians of f̄, its defects being zero.
        """
        X, U = np.asarray(states_guess, float), np.asarray(inputs_guess, float)
        fast = self.condensed and self._fast_path_applies()
        total = 0.0
        multipliers, rho, previous_step, pins = None, None, np.inf, None
        qps, converged = 0, False
        for _ in range(self.iterations):
            qps += 1
            X_guess, U_guess = X, U
            solution = None
            if fast:
                solution = self._solve_condensed(
                    X, U, rollout and qps == 1, multipliers
                )
            if solution is not None:
                self.last_path = "condensed"
                self.clipped = False
            else:
                guess = np.concatenate([X.ravel(), U.ravel()])
                self.linearize(X, U)
                if self.exact_hessian:
                    if multipliers is None:
                        multipliers = self.adjoint_multipliers(X)
                    pins = pins or self._pins()
                    # Start the search for ρ below the last iteration's (ρ is
                    # at most 4x larger than needed; a larger ρ costs accuracy).
                    self._set_curvature(X, U, multipliers, pins, rho and rho / 4.0)
                    rho = self.penalty
                solution, result = self._solve_with_result(
                    self._solver, self._options, guess
                )
                self.last_path = "full"
            total += solution.solve_time
            if not solution.success:
                break
            X, U = solution.states, solution.inputs
            if self.exact_hessian and self.last_path == "full":
                multipliers = result.GetDualSolution(self.dynamics).reshape(
                    self.horizon, self._n
                )
                # Report J alone, without the curvature costs.
                W = self._block_values(X, U)
                blocks, linear, constants = self._curvature
                solution.cost -= float(
                    0.5 * np.einsum("ki,kij,kj->", W, blocks, W)
                    + np.sum(linear * W)
                    + np.sum(constants)
                )
            last = qps == self.iterations
            if last and self.tolerance == 0.0:
                break  # k QPs, no test (the real-time mode)
            step = max(np.max(np.abs(X - X_guess)), np.max(np.abs(U - U_guess)))
            if step <= self.tolerance or (
                self.exact_hessian
                and self._error_estimate(step, previous_step) <= self.tolerance
            ):
                converged = True
                break
            if last:
                break
            previous_step = step
            if self.exact_hessian and self.last_path == "condensed":
                multipliers = self._condensed_multipliers(solution)
        solution.solve_time = total
        solution.iterations = qps
        solution.converged = converged and solution.success
        return solution

    def _error_estimate(self, step, previous_step):
        """The exact SQP's distance from the fixed point after a step d_k,
        estimated from the last two steps: with the exact Hessian the steps
        contract quadratically, θ_{k+1} ≈ θ_k² for θ_k = d_k / d_{k−1}, so the
        error is about θ²·d_k/(1 − θ); after clipping (linear convergence) it
        is θ·d_k/(1 − θ)."""
        theta = step / previous_step
        if not (np.isfinite(previous_step) and theta < 1.0):
            return np.inf
        rate = theta if self.clipped else theta**2
        return rate * step / (1.0 - theta)

    def _dynamics_jacobian(self, A, B):
        return _dynamics_jacobian(A, B, self._jac_rows, self._jac_cols, self._vars.size)

    def _program_counts(self):
        prog = self._prog
        return (
            prog.num_vars(),
            prog.num_indeterminates(),
            len(prog.GetAllCosts()),
            len(prog.GetAllConstraints()),
        )

    def _fast_path_applies(self):
        # Only a program someone has read (``prog``) can hold more than this
        # class put in it.
        return (
            self._x0_pinned
            and not self._bounded_states
            and not (self._exposed and self._program_counts() != self._counts)
        )

    def _solve_condensed(self, X, U, rollout=False, multipliers=None):
        """One condensed QP about (X, U), or None to solve the full one; for
        the exact SQP with the Lagrangian's Hessian at ``multipliers`` (from
        the guess when None)."""
        start = time.perf_counter()
        N, n, m = self.horizon, self._n, self._m
        G = self._sens
        # G[i] = ∂x_{i+1}/∂(1, u): G[i] = A_i G[i−1] + [d_i, 0.., B_i, ..0],
        # d_i = f̄(x̄_i, ū_i) − x̄_{i+1} the defect (zero for a rollout).
        G.fill(0.0)
        if rollout:
            A, B = self.model.nominal_jacobians_batch(X[:-1], U)
        else:
            F, A, B = self.model.nominal_linearization_batch(X[:-1], U)
            G[:, :, 0] = F - X[1:]
        offset = self._state_lower[0] - X[0]  # zero for a guess rolled out from x_0
        offset_nonzero = offset.any()
        if offset_nonzero:
            G[0, :, 0] += A[0] @ offset
        G.reshape(-1)[self._b_positions] = B.ravel()
        for A_i, (previous, response) in zip(A[1:], self._sens_steps):
            np.matmul(A_i, previous, out=response)
        if not rollout or offset_nonzero:
            free = G[:, :, 0]  # δ_i = A_i δ_{i−1} + d_i
            for i in range(1, N):
                free[i] += A[i] @ free[i - 1]
        Gm = G.reshape(N * n, 1 + N * m)
        Gamma = Gm[:, 1:]
        x_hat = X[1:] + G[:, :, 0]  # the states for u = ū
        if self.exact_hessian:
            offsets = np.zeros((N, n + m))  # t_i: δw_i at v = 0
            offsets[0, :n] = offset
            offsets[1:, :n] = G[:-1, :, 0]
        W = self._state_weights_1
        # G's first column becomes x̂ − x^r, so that one product W G holds
        # ½ the gradient of the state cost at x̂, y = W (x̂ − x^r), and WΓ.
        np.subtract(x_hat, self._state_reference[1:], out=G[:, :, 0])
        # The cost in v = u − ū: ½ vᵀHv + gᵀv + const, with
        # H = 2 (ΓᵀWΓ + R̄) and g = 2 Γᵀy + 2 R̄ (ū − u^r).
        if N < _ADJOINT_HORIZON:
            M = Gamma.T @ np.matmul(W, G).reshape(N * n, 1 + N * m)  # [Γᵀy | ΓᵀWΓ]
        else:
            # By the adjoint recursion, O(N²) instead of the O(N³) product:
            # Y_k = [y_k | W_k Γ_k] + A_kᵀ Y_{k+1}, row block j = B_jᵀ Y_{j+1}.
            Y = np.matmul(W, G)
            for k in range(N - 2, -1, -1):
                Y[k] += A[k + 1].T @ Y[k + 1]
            M = np.matmul(B.transpose(0, 2, 1), Y).reshape(N * m, 1 + N * m)
        H = M[:, 1:] + M[:, 1:]
        H += self._input_hessian
        g = 2.0 * M[:, 0] + self._input_hessian @ (U - self._input_reference).ravel()
        if self.exact_hessian:
            if multipliers is None:
                multipliers = self._adjoint(A, self._state_gradient(X))
            D = self.model.nominal_hessians_batch(X[:-1], U, multipliers)
            T = self._stage_map
            T[1:, :n, :] = G[:-1, :, 1:]
            DT = np.matmul(D, T).reshape(-1, N * m)
            # + ½ Σ (T_i v + t_i)ᵀ D_i (T_i v + t_i). On the condensed
            # (feasible) set the full QP's ρ-penalty is zero: the reduced
            # Hessian must be positive definite itself, as it is near a
            # strict local minimum; else the full QP convexifies or clips.
            H += T.reshape(-1, N * m).T @ DT
            g += DT.T @ offsets.ravel()
            if _cholesky(H) is None:
                return None
        lower = (self._input_lower - U).ravel()
        upper = (self._input_upper - U).ravel()
        v = _box_qp(H, g, lower, upper)
        if v is None:
            return None
        inputs = U + v.reshape(N, m)
        states = np.empty((N + 1, n))
        states[0] = self._state_lower[0]
        states[1:] = x_hat + (Gamma @ v).reshape(N, n)
        cost = self._cost(states, inputs)
        if self.exact_hessian:
            # What the QP's multipliers are computed from, should another QP
            # follow (:meth:`_condensed_multipliers`).
            self._condensed_terms = (A, D, X, U)
        elapsed = time.perf_counter() - start
        return TrajectorySolution(
            states=states,
            inputs=inputs,
            success=math.isfinite(cost),
            status=SolutionResult.kSolutionFound,
            cost=cost,
            solve_time=elapsed,
        )

    def _condensed_multipliers(self, solution):
        """The condensed exact QP's λ: the adjoint recursion on its gradient
        in x_1..x_N, the tracking cost's plus the curvature's of stages
        1..N−1 about the QP's linearization point."""
        A, D, X, U = self._condensed_terms
        states, inputs = solution.states, solution.inputs
        n = self._n
        gradient = self._state_gradient(states)
        stage = np.concatenate([states[:-1] - X[:-1], inputs - U], axis=1)
        gradient[:-1] += np.matmul(D[1:, :n], stage[1:, :, None])[:, :, 0]
        return self._adjoint(A, gradient)

    def _state_gradient(self, states):
        """∇ of the tracking cost in x_1..x_N at ``states``: (N, n)."""
        error = (states[1:] - self._state_reference[1:])[:, :, None]
        return 2.0 * np.matmul(self._state_weights_1, error)[:, :, 0]

    def _adjoint(self, A, gradient):
        """λ (N, n) with gradient_{k−1} = λ_{k−1} − A_kᵀ λ_k for x_1..x_N
        (``gradient`` (N, n)), Drake's sign convention ∇J = ∇cᵀλ."""
        lam = np.empty_like(gradient)
        lam[-1] = gradient[-1]
        for k in range(self.horizon - 1, 0, -1):
            lam[k - 1] = gradient[k - 1] + A[k].T @ lam[k]
        return lam

    def _cost(self, states, inputs):
        """The program's cost at (x, u), Σ ||x_i − x^r_i||²_{W_i} +
        ||u_i − u^r_i||²_R, from the errors (no cancellation)."""
        error = self._errors
        np.subtract(states, self._state_reference, out=self._state_errors)
        np.subtract(inputs, self._input_reference, out=self._input_errors)
        return 0.5 * float(error @ (self._tracking_hessian @ error))


#: From this horizon on, the NLP's dynamics are one constraint per knot
#: rather than one on all of z (a Python call per knot is slower for a
#: short horizon).
_KNOT_CONSTRAINT_HORIZON = 40
#: From this horizon on, the condensed Hessian is formed by the adjoint
#: recursion (a loop over the horizon) rather than one dense product.
_ADJOINT_HORIZON = 40
# From this horizon on, the exact SQP's convexity check factors the Hessian
# stage by stage (below it, one dense factorization is faster in numpy).
_STAGEWISE_HORIZON = 30


def _cholesky(H):
    """The Cholesky factor L of H, or None when H is not positive definite."""
    try:
        return np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return None


# np.linalg.solve's own LAPACK kernel (gesv) without the Python checks around
# it, which on the real-time QP's 20 variables cost as much as the solve.
# numpy has kept it there since 1.8; it is private, so should it move, the
# public function serves (the tests run both).
try:
    from numpy.linalg._umath_linalg import solve1 as _lapack_solve
except ImportError:
    _lapack_solve = None


def _solve(H, b):
    """H⁻¹ b for a square float64 H and a vector b; NaN where H is singular
    (which :func:`_box_qp` treats as unsolved)."""
    if _lapack_solve is None:
        try:
            return np.linalg.solve(H, b)
        except np.linalg.LinAlgError:
            return np.full(np.shape(b), np.nan)
    with np.errstate(invalid="ignore"):
        return _lapack_solve(H, b)


def _box_qp(H, g, lower, upper, max_iterations=50):
    """argmin ½ vᵀHv + gᵀv s.t. lower <= v <= upper for H ≻ 0, by the
    primal-dual active-set method (Hintermüller, Ito and Kunisch, 2003):
    guess the active bounds, solve the equality-constrained QP, re-guess
    from the primal and dual values, until the guess repeats; then the KKT
    conditions hold exactly (to rounding). None if it does not settle within
    ``max_iterations`` or the data are not finite (or the bounds cross).

    When the unconstrained minimizer is inside the bounds (the common case)
    it is the answer. Else the first guess is the bounds v = 0 sits on (the
    guess: in the MPC the shifted, clipped previous plan), if any, and, if
    none or should that not settle, the minimizer's violated bounds. The
    result is computed from the final active set alone, so a guess changes
    how many iterations it takes, never the bits of the answer.
    """
    v = _solve(H, -g)
    # The common case (NaN fails it too).
    if ((v <= upper) & (v >= lower)).all():
        return v
    if (lower > upper).any():
        return None  # infeasible: the full solve reports it
    at_upper = upper <= 0.0
    at_lower = (lower >= 0.0) & ~at_upper
    if at_upper.any() or at_lower.any():
        warm = _box_qp_iterate(H, g, lower, upper, max_iterations, at_upper, at_lower)
        if warm is not None:
            return warm
    if not all_finite(v):
        return None
    none = np.zeros(g.shape, bool)
    return _box_qp_iterate(H, g, lower, upper, max_iterations, none, none, v)


def _box_qp_iterate(H, g, lower, upper, max_iterations, at_upper, at_lower, v=None):
    """The iterations of :func:`_box_qp` from the active set (at_upper,
    at_lower), whose equality-constrained solution is ``v`` if given."""
    scale = 1.0 / np.diag(H)
    if v is None:
        v, mu = _active_set_solve(H, g, lower, upper, at_upper, at_lower)
    else:
        mu = np.zeros_like(g)  # −∇: > 0 at an active upper bound, < 0 at a lower
    for _ in range(max_iterations):
        trial = v + scale * mu
        new_upper = trial > upper
        new_lower = (trial < lower) & ~new_upper
        if np.array_equal(new_upper, at_upper) and np.array_equal(new_lower, at_lower):
            if not all_finite(v):
                return None  # a singular system: the full solve reports it
            return np.clip(v, lower, upper)  # away only by rounding
        at_upper, at_lower = new_upper, new_lower
        v, mu = _active_set_solve(H, g, lower, upper, at_upper, at_lower)
    return None


def _active_set_solve(H, g, lower, upper, at_upper, at_lower):
    """The minimizer v with the active bounds held and the multipliers
    mu = −∇ on them (zero on the free variables)."""
    active = at_upper | at_lower
    v = np.where(at_upper, upper, lower)
    free = np.flatnonzero(~active)
    v[free] = 0.0
    if free.size:
        rhs = -(g[free] + H[free] @ v)
        v[free] = _solve(H[free[:, None], free], rhs)
    mu = -(H @ v + g)
    mu[free] = 0.0
    return v, mu


def make_trajectory_program(
    model, horizon, Q, R, Qf, solver, max_iterations, iterations=1, tolerance=0.0
):
    """An NLP program for "snopt"/"ipopt", a linearized one for "osqp"/"clarabel",
    the exact-Hessian SQP for "sqp" (``iterations`` and ``tolerance`` are then
    its QP limit and step tolerance)."""
    if solver in QP_SOLVERS + EXACT_SOLVERS:
        exact = solver in EXACT_SOLVERS
        return LinearizedTrajectoryProgram(
            model,
            horizon,
            Q,
            R,
            Qf,
            EXACT_SQP_QP_SOLVER if exact else solver,
            max_iterations,
            iterations,
            tolerance,
            exact_hessian=exact,
        )
    return TrajectoryProgram(model, horizon, Q, R, Qf, solver, max_iterations)
