"""QPs on the linearized dynamics: the real-time iteration and the exact-Hessian
SQP, each QP condensed (:mod:`~drake_deepmpc.optimization.condensing`, DAQP) or
solved whole by a Drake solver, as the backend says."""

from __future__ import annotations

import numpy as np

from drake_deepmpc.numerics import cholesky_or_none
from drake_deepmpc.optimization.backends import (
    Sqp,
    make_solver,
    qp_options,
    qp_solver,
)
from drake_deepmpc.optimization.condensing import (
    CondensedQp,
    adjoint,
    check_condensable,
    program_counts,
)
from drake_deepmpc.optimization.nlp import dynamics_jacobian, jacobian_pattern
from drake_deepmpc.optimization.problem import TrajectoryProblem, TrajectorySolution

# From this horizon on, the exact SQP's convexity check factors the Hessian
# stage by stage (below it, one dense factorization is faster in numpy).
_STAGEWISE_HORIZON = 30


class LinearizedTrajectoryProgram(TrajectoryProblem):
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

    Condensed (a backend whose QP solver is DAQP:
    :mod:`~drake_deepmpc.optimization.condensing`), each QP is the same
    problem on the linearized dynamics' solution set, where the ρ term
    vanishes. Where it cannot be solved (DAQP finds no solution, or the exact
    SQP's reduced Hessian is not positive definite), that QP is solved whole
    by Clarabel, with ρ and the clipping above. The condensed QP's λ are the
    adjoint recursion on its own gradient at its solution, the curvature's
    included (the QP's duals: no bound constrains x_1..x_N).

    Args:
        model, horizon, Q, R, Qf: As for
            :class:`~drake_deepmpc.optimization.nlp.TrajectoryProgram`.
        backend: A :class:`~drake_deepmpc.optimization.backends.Sqp` (the
            exact SQP) or :class:`~drake_deepmpc.optimization.backends.Qp`
            (the real-time iteration): the QP solver, the most QPs k a
            solve takes and the step tolerance (0: always k QPs).
    """

    def __init__(self, model, horizon, Q, R, Qf, backend):
        super().__init__(model, horizon, Q, R, Qf, one_tracking_cost=True)
        self.backend = backend
        self.exact_hessian = isinstance(backend, Sqp)
        name, options = qp_solver(backend)
        condensed = name == "daqp"
        # The whole QPs DAQP leaves unsolved go to Clarabel, on its defaults.
        whole = "clarabel" if condensed else name
        self._solver, self._options = make_solver(
            whole, qp_options(whole, {} if condensed else options)
        )
        self._jac_rows, self._jac_cols = jacobian_pattern(
            self.horizon, self._n, self._m
        )
        self.iterations = int(backend.iterations)
        self.tolerance = float(backend.tolerance)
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
            self._block_entries = block_entries(N, n, m)
            self._curvature = None  # (blocks, linear, constants) of the costs
            self.penalty = np.nan  # ρ of the last set_curvature
        #: Whether the exact SQP's last full QP clipped its curvature.
        self.clipped = False
        #: "condensed" or "full": how the last QP was solved.
        self.last_path = None
        self._counts = program_counts(self._prog)
        self._condensed = (
            CondensedQp(N, n, m, self._state_weights[1:], self._input_weight, options)
            if condensed
            else None
        )
        # The errors (x − x^r, u − u^r) of the cost, in one flat buffer.
        self._errors = np.empty(self._vars.size)
        self._state_errors = self._errors[: self._nx].reshape(N + 1, n)
        self._input_errors = self._errors[self._nx :].reshape(N, m)
        self._state_weights_1 = np.ascontiguousarray(self._state_weights[1:])

    def linearize(self, states, inputs):
        """Sets the dynamics' linearization about x̄ (N+1, n), ū (N, m).

        Args:
            states: x̄ (N+1, n).
            inputs: ū (N, m).
        """
        X, U = np.asarray(states), np.asarray(inputs)
        F, A, B = self.model.nominal_linearization_batch(X[:-1], U)
        c = F - np.einsum("kij,kj->ki", A, X[:-1]) - np.einsum("kij,kj->ki", B, U)
        self._linearization = (A, B, c)
        self.dynamics.evaluator().UpdateCoefficients(
            self._dynamics_jacobian(A, B), c.ravel()
        )

    def adjoint_multipliers(self, states):
        """λ (N, n) that make the Lagrangian stationary in x_1..x_N at x̄
        (N+1, n), with the A_i of the last :meth:`linearize`.

        Args:
            states: x̄ (N+1, n).
        """
        gradient = self.state_gradient(np.asarray(states, dtype=float))
        return adjoint(self._linearization[0], gradient)

    def set_curvature(self, states, inputs, multipliers):
        """Sets the curvature costs for the Lagrangian's Hessian about (x̄, ū)
        (the last :meth:`linearize`) with multipliers λ (N, n).

        Args:
            states: x̄ (N+1, n).
            inputs: ū (N, m).
            multipliers: λ (N, n).
        """
        self._set_curvature(states, inputs, multipliers, self._pins(), None)

    def _set_curvature(self, states, inputs, multipliers, pins, start):
        X, U = np.asarray(states), np.asarray(inputs)
        D = self.model.nominal_hessians_batch(X[:-1], U, multipliers)
        # The program's Hessian without the curvature, for positive_definite.
        tracking = (self._tracking_hessian, self._block_entries)
        tracking += (self._state_weights, self._input_weight)
        D = np.pad(D, ((0, 0), (0, self._n), (0, self._n)))  # on (x_i, u_i, x_{i+1})
        blocks, linear, constants, self.penalty, self.clipped = convexify(
            D, X, U, self._linearization, pins, start, tracking
        )
        self._curvature = (blocks, linear, constants)
        for cost, K, b, k in zip(self.curvature_costs, blocks, linear, constants):
            # Not convex alone (D_i is indefinite); the program's Hessian is.
            cost.evaluator().UpdateCoefficients(K, b, k, is_convex=True)

    def _pins(self):
        return pin_blocks(self._lower, self._upper, self.horizon, self._n, self._m)

    def solve(self, states_guess, inputs_guess, rollout=False) -> TrajectorySolution:
        """k (S)QP iterations from the guess (x (N+1, n), u (N, m)).

        Under a condensed backend each QP is condensed and solved by DAQP
        (whole by Clarabel where that QP cannot be: see the class); the
        condensed QP reads what the setters (:meth:`set_state_bounds`,
        :meth:`set_input_bounds`, :meth:`set_reference`) stored and leaves
        the ``dynamics`` binding's coefficients and the curvature costs as
        they were (the whole solve and :meth:`linearize` set them);
        ``last_path`` says how the last QP was solved. A condensed backend
        solves only the package's own program (:meth:`check_backend`).

        ``rollout`` says that the guess's states are the nominal rollout of
        its inputs from x_0, x_{i+1} = f̄(x_i, u_i) (as the MPC's shifted
        guess, ``model.nominal_rollout``, is): the first condensed QP then
        takes only the Jacobians of f̄, its defects being zero.

        Args:
            states_guess: The initial guess's states (N+1, n).
            inputs_guess: The initial guess's inputs (N, m).
            rollout: Whether the guess's states are the nominal rollout of its
                inputs from x_0.

        Raises:
            ValueError: under a condensed backend, from :meth:`check_backend`.
        """
        X, U = np.asarray(states_guess, float), np.asarray(inputs_guess, float)
        condensed = self._condensed
        if condensed is not None:
            self.check_backend()
        total = 0.0
        multipliers, rho, previous_step, pins = None, None, np.inf, None
        qps, converged = 0, False
        for _ in range(self.iterations):
            qps += 1
            X_guess, U_guess = X, U
            solution = None
            if condensed is not None:
                solution = condensed.solve(
                    self, X, U, rollout and qps == 1, multipliers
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
                solution.cost -= curvature_cost(X, U, self._curvature)
            last = qps == self.iterations
            if last and self.tolerance == 0.0:
                # k QPs, no test (the real-time mode): what the backend asks.
                converged = True
                break
            step = max(np.max(np.abs(X - X_guess)), np.max(np.abs(U - U_guess)))
            if step <= self.tolerance or (
                self.exact_hessian
                and error_estimate(step, previous_step, self.clipped) <= self.tolerance
            ):
                converged = True
                break
            if last:
                break
            previous_step = step
            if self.exact_hessian and self.last_path == "condensed":
                multipliers = condensed.multipliers(self, solution)
        solution.solve_time = total
        solution.iterations = qps
        solution.converged = converged and solution.success
        return solution

    def _dynamics_jacobian(self, A, B):
        return dynamics_jacobian(A, B, self._jac_rows, self._jac_cols, self._vars.size)

    def check_backend(self):
        """ValueError unless the backend can solve the program as it stands:
        a condensed one needs the package's own program (the counts of
        variables, costs and constraints are those at construction), x_0
        pinned and no x_i, i >= 1, bounded."""
        if self._condensed is not None:
            extended = self._exposed and program_counts(self._prog) != self._counts
            check_condensable(
                self.backend, self.data, self.later_states_bounded, extended
            )

    def state_gradient(self, states):
        """∇ of the tracking cost in x_1..x_N at ``states``: (N, n).

        Args:
            states: The states x_0..x_N (N+1, n).
        """
        error = (states[1:] - self._state_reference[1:])[:, :, None]
        return 2.0 * np.matmul(self._state_weights_1, error)[:, :, 0]

    def cost(self, states, inputs):
        """The program's cost at (x, u), Σ ||x_i − x^r_i||²_{W_i} +
        ||u_i − u^r_i||²_R, from the errors (no cancellation).

        Args:
            states: x (N+1, n).
            inputs: u (N, m).
        """
        error = self._errors
        np.subtract(states, self._state_reference, out=self._state_errors)
        np.subtract(inputs, self._input_reference, out=self._input_errors)
        return 0.5 * float(error @ (self._tracking_hessian @ error))


def block_entries(horizon, num_states, num_inputs):
    """The flat indices, in the program's (z, z) Hessian, of the entries of
    each curvature block on (x_i, u_i, x_{i+1}), z = (x_0..x_N, u_0..u_{N−1}).

    Args:
        horizon, num_states, num_inputs: N, n, m.
    """
    N, n, m = horizon, num_states, num_inputs
    nx = (N + 1) * n
    blocks = np.array(
        [
            np.concatenate(
                [
                    i * n + np.arange(n),
                    nx + i * m + np.arange(m),
                    (i + 1) * n + np.arange(n),
                ]
            )
            for i in range(N)
        ]
    )
    size = nx + N * m
    return (blocks[:, :, None] * size + blocks[:, None, :]).ravel()


def pin_blocks(lower, upper, horizon, num_states, num_inputs):
    """The variables the bounds pin (lower = upper), split into the blocks
    (x_i, u_i, x_{i+1}), each variable in one block only (x_N in the
    last): a (N, d, d) diagonal of ones and the (N, d) pinned values.

    Args:
        lower, upper: The bounds on z = (x_0..x_N, u_0..u_{N−1}).
        horizon, num_states, num_inputs: N, n, m.
    """
    N, n, m = horizon, num_states, num_inputs
    nx = (N + 1) * n
    pinned = lower == upper
    values = np.where(pinned, lower, 0.0)
    blocks = []
    for v in (pinned.astype(float), values):
        out = np.zeros((N, 2 * n + m))
        out[:, :n] = v[: N * n].reshape(N, n)
        out[:, n : n + m] = v[nx:].reshape(N, m)
        out[-1, n + m :] = v[N * n : nx]
        blocks.append(out)
    return np.einsum("ki,ij->kij", blocks[0], np.eye(2 * n + m)), blocks[1]


def block_values(X, U):
    """The blocks' variables w_i = (x_i, u_i, x_{i+1}) at (X, U): (N, d).

    Args:
        X: States (N+1, n).
        U: Inputs (N, m).
    """
    return np.concatenate([X[:-1], U, X[1:]], axis=1)


def convexify(D, X, U, linearization, pins, start, tracking):
    """The curvature costs' (blocks, linear terms, constants, ρ, clipped):
    ½ (w_i − w̄_i)ᵀ D_i (w_i − w̄_i) plus ρ times the penalty on the
    linearized dynamics and the pins, ρ raised fourfold from ``start`` (or
    from the D_i's scale) up to 8 times until the program's Hessian is
    positive definite (:func:`positive_definite`); else the D_i clipped to
    their positive semidefinite parts and ρ = 0.

    Args:
        D: The Lagrangian's Hessians on the blocks (N, d, d).
        X: The linearization point's states x̄ (N+1, n).
        U: The linearization point's inputs ū (N, m).
        linearization: (A, B, c) of the linearized dynamics.
        pins: The pinned variables, from :func:`pin_blocks`.
        start: The first ρ to try, or None.
        tracking: The last arguments of :func:`positive_definite` (the
            tracking cost's Hessian, the blocks' entries in it, the weights).
    """
    A, B, c = linearization
    N, n = c.shape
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
    clipped = False
    for _ in range(8):
        if positive_definite(D + rho * penalty, *tracking):
            break
        rho *= 4.0
    else:
        # λ far from the solution's: the Hessian is indefinite on the
        # constraints' null space too. Clip D_i; the cost's Hessian keeps
        # the sum convex without ρ, which only worsens the conditioning.
        values, vectors = np.linalg.eigh(D)
        D = np.einsum("kij,kj,klj->kil", vectors, np.maximum(values, 0), vectors)
        clipped = True
        rho = 0.0
    blocks = D + rho * penalty
    W = block_values(X, U)
    DW = np.einsum("kij,kj->ki", D, W)
    linear = rho * penalty_linear - DW
    constants = 0.5 * np.sum(DW * W, axis=1) + rho * penalty_constant
    return blocks, linear, constants, float(rho), clipped


def curvature_cost(X, U, curvature):
    """The curvature costs' value at (X, U).

    Args:
        X: States (N+1, n).
        U: Inputs (N, m).
        curvature: The costs' (blocks, linear terms, constants).
    """
    W = block_values(X, U)
    blocks, linear, constants = curvature
    return float(
        0.5 * np.einsum("ki,kij,kj->", W, blocks, W)
        + np.sum(linear * W)
        + np.sum(constants)
    )


def positive_definite(blocks, hessian, entries, state_weights, input_weight):
    """Whether the program's Hessian, the cost's plus the curvature
    ``blocks``, is positive definite, by a Cholesky factorization: of the
    dense Hessian for a short horizon; stage by stage for a long one,
    where the dense one's O((N·(n+m))³) would dominate the sample.

    Args:
        blocks: The curvature blocks (N, d, d).
        hessian: The tracking cost's Hessian in z.
        entries: The blocks' flat indices in it (:func:`block_entries`).
        state_weights: W_0..W_N (N+1, n, n).
        input_weight: R (m, m).
    """
    if len(blocks) < _STAGEWISE_HORIZON:
        return dense_positive_definite(blocks, hessian, entries)
    return stagewise_positive_definite(blocks, state_weights, input_weight)


def dense_positive_definite(blocks, hessian, entries):
    """:func:`positive_definite` by one dense factorization.

    Args:
        blocks: The curvature blocks (N, d, d).
        hessian: The tracking cost's Hessian in z.
        entries: The blocks' flat indices in it (:func:`block_entries`).
    """
    size = len(hessian)
    H = hessian + np.bincount(
        entries, weights=blocks.ravel(), minlength=size * size
    ).reshape(size, size)
    return cholesky_or_none(H) is not None


def stagewise_positive_definite(blocks, state_weights, input_weight):
    """:func:`positive_definite` by a block Cholesky factorization.

    Args:
        blocks: The curvature blocks (N, d, d).
        state_weights: W_0..W_N (N+1, n, n).
        input_weight: R (m, m).
    """
    # Ordered by stage, (x_0, u_0), (x_1, u_1), …, x_N, the Hessian is
    # block tridiagonal: block i couples stage i only with x_{i+1}. Its
    # block Cholesky factorization carries into x_{i+1} the Schur
    # complement of stage i, O(N·(n+m)³) in all.
    n = state_weights.shape[-1]
    d = n + len(input_weight)
    W, R = 2.0 * state_weights, 2.0 * input_weight
    carry = np.zeros((n, n))
    for i, block in enumerate(blocks):
        S = block[:d, :d].copy()
        S[:n, :n] += W[i] + carry
        S[n:, n:] += R
        L = cholesky_or_none(S)
        if L is None:
            return False
        E = np.linalg.solve(L, block[:d, d:])  # L⁻¹ O_iᵀ, O_i = block[d:, :d]
        carry = block[d:, d:] - E.T @ E
    return cholesky_or_none(W[-1] + carry) is not None


def error_estimate(step, previous_step, clipped):
    """The exact SQP's distance from the fixed point after a step d_k,
    estimated from the last two steps: with the exact Hessian the steps
    contract quadratically, θ_{k+1} ≈ θ_k² for θ_k = d_k / d_{k−1}, so the
    error is about θ²·d_k/(1 − θ); after clipping (linear convergence) it
    is θ·d_k/(1 − θ).

    Args:
        step: d_k, the last step's largest change of a variable.
        previous_step: d_{k−1} (inf for the first step).
        clipped: Whether the last QP clipped its curvature.
    """
    theta = step / previous_step
    if not (np.isfinite(previous_step) and theta < 1.0):
        return np.inf
    rate = theta if clipped else theta**2
    return rate * step / (1.0 - theta)
