"""The condensed QP: the states eliminated by the linearized dynamics,
x = x̂ + Γ (u − ū), leave a dense strictly convex QP in the N·m inputs with
box bounds only, solved by DAQP (Arnström, Bemporad and Axehill, a dual
active-set method in C: exact on its final active set, about 10 µs on the
paper's 20 inputs).

The states are the linearized rollout of the inputs; ``cost`` is the
program's cost there. For the exact SQP the QP's Hessian in the inputs, the
tracking cost's plus Σ_i T_iᵀ D_i T_i (T_i = ∂(x_i, u_i)/∂u), must be positive
definite by itself, as it is near a strict local minimum; where it is not,
the caller solves that QP whole (see
:class:`~drake_deepmpc.optimization.sqp.LinearizedTrajectoryProgram`).
"""

from __future__ import annotations

import math
import time

import daqp
import numpy as np
from pydrake.solvers import SolutionResult

from drake_deepmpc.numerics import all_finite, cholesky_or_none
from drake_deepmpc.optimization.backends import option_values
from drake_deepmpc.optimization.problem import TrajectorySolution

#: From this horizon on, the condensed Hessian is formed by the adjoint
#: recursion (a loop over the horizon) rather than one dense product.
_ADJOINT_HORIZON = 40


class CondensedQp:
    """The buffers of one program's condensed QPs (one per program, so per
    Context) and the terms of the last one, for its multipliers.

    Args:
        horizon, num_states, num_inputs: N, n, m.
        state_weights: W_1..W_N (N, n, n), the tracking cost's state weights.
        input_weight: R (m, m).
        settings: DAQP's settings (keyword arguments of `daqp.solve`).
    """

    def __init__(
        self, horizon, num_states, num_inputs, state_weights, input_weight, settings
    ):
        N, n, m = horizon, num_states, num_inputs
        self._shape = (N, n, m)
        self._state_weights_1 = np.ascontiguousarray(state_weights)
        self._input_hessian = np.kron(np.eye(N), 2.0 * np.asarray(input_weight))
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
        # Each B_i's block of G (the columns of u_i in G[i]) as one strided
        # (N, n, m) view: a step of i moves one row block down and m
        # columns right. One copy into it costs a fraction of an indexed
        # assignment's.
        s0, s1, s2 = self._sens.strides
        self._b_blocks = np.lib.stride_tricks.as_strided(
            self._sens[:, :, 1:], shape=(N, n, m), strides=(s0 + m * s2, s1, s2)
        )
        # Views of G that every QP reads: its free-response column, and the
        # (N·n, 1 + N·m) matrix with Γ in its input columns.
        self._free = self._sens[:, :, 0]
        self._sens_rows = self._sens.reshape(N * n, 1 + N * m)
        self._gamma = self._sens_rows[:, 1:]
        self._weighted = np.empty_like(self._sens)  # W G
        self._weighted_rows = self._weighted.reshape(N * n, 1 + N * m)
        # The exact SQP's stage variables w_i = (x_i, u_i) as functions of the
        # condensed QP's v: δw_i = T_i v + t_i, T_i = [Γ_i; E_i] (Γ_0 = 0: x_0
        # is pinned; E_i picks v_i).
        self._stage_map = np.zeros((N, n + m, N * m))
        for i in range(N):
            self._stage_map[i, n:, i * m : (i + 1) * m] = np.eye(m)
        self._no_constraints = np.zeros((0, N * m))
        self._settings = option_values(settings)
        self._terms = None  # (A, D, X̄, Ū) of the last exact condensed QP

    def solve(self, program, X, U, rollout=False, multipliers=None):
        """One condensed QP of ``program`` about (X, U), or None where it
        cannot be solved (then the whole QP is); for the exact SQP with the
        Lagrangian's Hessian at ``multipliers`` (from the guess when None).
        ``rollout``: the guess's states are the nominal rollout of its inputs
        from x_0, so the defects are zero and only the Jacobians are taken.

        Args:
            program: The linearized program
                (:class:`~drake_deepmpc.optimization.sqp.LinearizedTrajectoryProgram`)
                whose bounds, reference and weights the QP reads.
            X: The linearization point's states x̄ (N+1, n).
            U: The linearization point's inputs ū (N, m).
            rollout: Whether X is the nominal rollout of U from x_0.
            multipliers: The dynamics' multipliers λ (N, n) for the exact SQP's
                Hessian, or None.
        """
        start = time.perf_counter()
        N, n, m = self._shape
        G = self._sens
        # G[i] = ∂x_{i+1}/∂(1, u): G[i] = A_i G[i−1] + [d_i, 0.., B_i, ..0],
        # d_i = f̄(x̄_i, ū_i) − x̄_{i+1} the defect (zero for a rollout).
        # Only the free column changes from one QP to the next: the input
        # columns above each B_i stay the zeros they were made as.
        free = self._free
        if rollout:
            A, B = program.model.nominal_jacobians_batch(X[:-1], U)
            free.fill(0.0)
        else:
            F, A, B = program.model.nominal_linearization_batch(X[:-1], U)
            np.subtract(F, X[1:], out=free)
        data = program.data
        offset = data.state_lower[0] - X[0]  # zero for a guess rolled out from x_0
        offset_nonzero = offset.any()
        if offset_nonzero:
            G[0, :, 0] += A[0] @ offset
        self._b_blocks[...] = B
        for A_i, (previous, response) in zip(A[1:], self._sens_steps):
            np.matmul(A_i, previous, out=response)
        x_hat = X[1:]  # the states for u = ū: the guess's for a rollout from x_0
        if not rollout or offset_nonzero:  # δ_i = A_i δ_{i−1} + d_i
            for i in range(1, N):
                free[i] += A[i] @ free[i - 1]
            x_hat = x_hat + free
        Gamma = self._gamma
        if program.exact_hessian:
            offsets = np.zeros((N, n + m))  # t_i: δw_i at v = 0
            offsets[0, :n] = offset
            offsets[1:, :n] = G[:-1, :, 0]
        W = self._state_weights_1
        # G's first column becomes x̂ − x^r, so that one product W G holds
        # ½ the gradient of the state cost at x̂, y = W (x̂ − x^r), and WΓ.
        np.subtract(x_hat, data.state_reference[1:], out=free)
        # The cost in v = u − ū: ½ vᵀHv + gᵀv + const, with
        # H = 2 (ΓᵀWΓ + R̄) and g = 2 Γᵀy + 2 R̄ (ū − u^r).
        if N < _ADJOINT_HORIZON:
            np.matmul(W, G, out=self._weighted)
            M = Gamma.T @ self._weighted_rows  # [Γᵀy | ΓᵀWΓ]
        else:
            # By the adjoint recursion, O(N²) instead of the O(N³) product:
            # Y_k = [y_k | W_k Γ_k] + A_kᵀ Y_{k+1}, row block j = B_jᵀ Y_{j+1}.
            Y = np.matmul(W, G)
            for k in range(N - 2, -1, -1):
                Y[k] += A[k + 1].T @ Y[k + 1]
            M = np.matmul(B.transpose(0, 2, 1), Y).reshape(N * m, 1 + N * m)
        H = M[:, 1:] + M[:, 1:]
        H += self._input_hessian
        g = 2.0 * M[:, 0] + self._input_hessian @ (U - data.input_reference).ravel()
        if program.exact_hessian:
            if multipliers is None:
                multipliers = adjoint(A, program.state_gradient(X))
            D = program.model.nominal_hessians_batch(X[:-1], U, multipliers)
            T = self._stage_map
            T[1:, :n, :] = G[:-1, :, 1:]
            DT = np.matmul(D, T).reshape(-1, N * m)
            # + ½ Σ (T_i v + t_i)ᵀ D_i (T_i v + t_i). On the condensed
            # (feasible) set the full QP's ρ-penalty is zero: the reduced
            # Hessian must be positive definite itself, as it is near a
            # strict local minimum; else the full QP convexifies or clips.
            H += T.reshape(-1, N * m).T @ DT
            g += DT.T @ offsets.ravel()
            if cholesky_or_none(H) is None:
                return None
        lower = (data.input_lower - U).ravel()
        upper = (data.input_upper - U).ravel()
        v, _, exitflag, _ = daqp.solve(
            H, g, self._no_constraints, upper, lower, **self._settings
        )
        if exitflag != 1:
            return None
        # DAQP meets an active bound to rounding (~1e-16): exactly, as Ū.
        np.minimum(np.maximum(v, lower), upper, out=v)
        inputs = U + v.reshape(N, m)
        states = np.empty((N + 1, n))
        states[0] = data.state_lower[0]
        states[1:] = x_hat + (Gamma @ v).reshape(N, n)
        cost = program.cost(states, inputs)
        if program.exact_hessian:
            # What the QP's multipliers are computed from, should another QP
            # follow (:meth:`multipliers`).
            self._terms = (A, D, X, U)
        elapsed = time.perf_counter() - start
        return TrajectorySolution(
            states=states,
            inputs=inputs,
            success=math.isfinite(cost),
            status=SolutionResult.kSolutionFound,
            cost=cost,
            solve_time=elapsed,
        )

    def multipliers(self, program, solution):
        """The condensed exact QP's λ: the adjoint recursion on its gradient
        in x_1..x_N, the tracking cost's plus the curvature's of stages
        1..N−1 about the QP's linearization point.

        Args:
            program: The program the QP was condensed from.
            solution: The QP's solution, a
                :class:`~drake_deepmpc.optimization.problem.TrajectorySolution`.
        """
        A, D, X, U = self._terms
        states, inputs = solution.states, solution.inputs
        n = self._shape[1]
        gradient = program.state_gradient(states)
        stage = np.concatenate([states[:-1] - X[:-1], inputs - U], axis=1)
        gradient[:-1] += np.matmul(D[1:, :n], stage[1:, :, None])[:, :, 0]
        return adjoint(A, gradient)


def adjoint(A, gradient):
    """λ (N, n) with gradient_{k−1} = λ_{k−1} − A_kᵀ λ_k for x_1..x_N
    (``gradient`` (N, n)), Drake's sign convention ∇J = ∇cᵀλ.

    Args:
        A: The dynamics' Jacobians ∂f̄/∂x at each knot (N, n, n).
        gradient: The cost's gradient in x_1..x_N (N, n).
    """
    lam = np.empty_like(gradient)
    lam[-1] = gradient[-1]
    for k in range(len(gradient) - 1, 0, -1):
        lam[k - 1] = gradient[k - 1] + A[k].T @ lam[k]
    return lam


def program_counts(prog):
    """The counts of ``prog``'s variables, indeterminates, costs and
    constraints, whose change says that it was extended.

    Args:
        prog: A Drake ``MathematicalProgram``.
    """
    return (
        prog.num_vars(),
        prog.num_indeterminates(),
        len(prog.GetAllCosts()),
        len(prog.GetAllConstraints()),
    )


def check_condensable(backend, data, bounded, extended):
    """ValueError unless the condensed ``backend`` can solve the program: it
    needs the package's own program, x_0 pinned and no x_i, i >= 1, bounded.

    Args:
        backend: The condensed backend, named in the error.
        data: The program's bounds (``state_lower``, ``state_upper``).
        bounded: Whether some x_i, i >= 1, has a finite bound.
        extended: Whether costs, constraints or variables were added.
    """
    x_lower, x_upper = data.state_lower[0], data.state_upper[0]
    x0_pinned = all_finite(x_lower) and bool((x_lower == x_upper).all())
    if extended or not x0_pinned or bounded:
        what = (
            "has costs, constraints or variables added to it"
            if extended
            else "bounds a state other than a pinned x_0"
        )
        raise ValueError(
            f"the trajectory program {what}, which the condensed backend "
            f"{backend!r} (QPs in the inputs alone, by DAQP) does not "
            "solve; allowed: a backend that solves the program whole, e.g. "
            "mpc.solver: !Sqp {qp: clarabel} or !Qp {solver: clarabel} "
            "(or !Snopt {})"
        )
