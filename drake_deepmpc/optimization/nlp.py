"""The NLP: the trajectory problem with the exact dynamics x_{i+1} = f̄(x_i, u_i),
for SNOPT or IPOPT."""

from __future__ import annotations

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

from drake_deepmpc.optimization.backends import make_solver, nlp_options
from drake_deepmpc.optimization.problem import TrajectoryProblem, TrajectorySolution

#: From this horizon on, the NLP's dynamics are one constraint per knot
#: rather than one on all of z (a Python call per knot is slower for a
#: short horizon).
KNOT_CONSTRAINT_HORIZON = 40


def jacobian_pattern(N, n, m):
    """(rows, cols) of the nonzeros of x_{i+1} − f̄(x_i, u_i), i < N, over
    z = (x_0..x_N, u_0..u_{N−1}): residual block i has them in x_{i+1} (the
    identity), x_i (−A_i, dense) and u_i (−B_i, dense).

    Args:
        N: The horizon.
        n: The number of states.
        m: The number of inputs.
    """
    # Block i's rows are x_i's columns, i·n + (0..n−1); its u_i's follow x_N's.
    x = np.arange(N * n).reshape(N, n)
    u = (N + 1) * n + np.arange(N * m).reshape(N, m)
    rows = [x, np.repeat(x, n, axis=1), np.repeat(x, m, axis=1)]
    cols = [x + n, np.tile(x, n), np.tile(u, n)]
    return np.concatenate(rows, axis=1).ravel(), np.concatenate(cols, axis=1).ravel()


def dynamics_jacobian(A, B, rows, cols, size):
    """The Jacobian of x_{i+1} − (A_i x_i + B_i u_i) over z = (x, u), dense,
    its nonzeros at (``rows``, ``cols``) (:func:`jacobian_pattern`).

    Args:
        A: ∂f̄/∂x at each knot (N, n, n).
        B: ∂f̄/∂u at each knot (N, n, m).
        rows: The nonzeros' rows, from :func:`jacobian_pattern`.
        cols: The nonzeros' columns, from :func:`jacobian_pattern`.
        size: The number of decision variables, (N+1)·n + N·m.
    """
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
        self._rows, self._cols = jacobian_pattern(horizon, n, m)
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
        J = dynamics_jacobian(A, B, self._rows, self._cols, self._identity.shape[0])
        gradient = ExtractGradient(z)
        # Drake's NLP wrappers seed the variables with the identity; skip the
        # (costly, dense) chain rule in that case.
        if gradient.shape != self._identity.shape or not np.array_equal(
            gradient, self._identity
        ):
            J = J @ gradient
        return InitializeAutoDiff(residual, J)


class TrajectoryProgram(TrajectoryProblem):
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
        backend: A :class:`~drake_deepmpc.optimization.backends.Snopt` or
            :class:`~drake_deepmpc.optimization.backends.Ipopt`.
    """

    def __init__(self, model, horizon, Q, R, Qf, backend):
        super().__init__(model, horizon, Q, R, Qf)
        self.backend = backend
        self._solver, self._options = make_solver(
            type(backend).__name__.lower(),
            nlp_options(backend, self.horizon * self._m),
        )
        N = self.horizon
        if N < KNOT_CONSTRAINT_HORIZON:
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
        is :class:`LinearizedTrajectoryProgram`'s hint, of no use here.

        Args:
            states_guess: The initial guess's states (N+1, n).
            inputs_guess: The initial guess's inputs (N, m).
            rollout: Ignored (the linearized program's hint).
        """
        guess = np.concatenate([np.ravel(states_guess), np.ravel(inputs_guess)])
        return self._solve_once(self._solver, self._options, guess)
