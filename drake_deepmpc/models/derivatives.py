"""The derivatives of a model's one-step map f̄ where the model gives none
of its own: Drake's autodiff, central differences, and the compiled
symbolic trace (:mod:`drake_deepmpc.models.symbolic`), checked against the
float model and autodiff before a model uses it."""

from __future__ import annotations

import numpy as np
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

from drake_deepmpc.models.symbolic import SymbolicDerivatives


def autodiff_jacobians(dynamics, num_states, x, u):
    """(A, B) = (∂f̄/∂x, ∂f̄/∂u) at (x, u) by one AutoDiffXd evaluation.

    Args:
        dynamics: f̄(x, u), which accepts AutoDiffXd arrays.
        num_states: n, the length of x.
        x: The state, an n-vector.
        u: The input, an m-vector.
    """
    n = num_states
    z = InitializeAutoDiff(np.concatenate([x, u])).ravel()
    J = ExtractGradient(dynamics(z[:n], z[n:]))
    return J[:, :n], J[:, n:]


def checked_trace(model):
    """The compiled :class:`SymbolicDerivatives` of ``model``, or None: when
    f and g do not trace, or the compiled f̄ or Jacobian disagree with the
    float model or autodiff at seeded samples of X × U.

    Args:
        model: A :class:`~drake_deepmpc.models.control_affine.ControlAffineModel`
            with its boxes X and U set.
    """
    try:
        compiled = SymbolicDerivatives.of_model(model)
        rng = np.random.default_rng(0)
        X = rng.uniform(model.state_lower, model.state_upper, (4, model.num_states))
        U = rng.uniform(model.input_lower, model.input_upper, (4, model.num_inputs))
        expected = [model.nominal_dynamics(x, u) for x, u in zip(X, U)]
        jacobians = [
            np.hstack(
                autodiff_jacobians(model.nominal_dynamics, model.num_states, x, u)
            )
            for x, u in zip(X, U)
        ]
    except (ArithmeticError, ValueError, TypeError, RuntimeError):
        return None
    Z = np.hstack([X, U])
    checks = [
        (compiled.dynamics(Z), expected),
        (compiled.jacobian(Z), jacobians),
        (_compiled_rollout_or_nan(compiled, X, U), expected),
    ]
    for actual, wanted in checks:
        wanted = np.asarray(wanted, dtype=float)
        if not np.allclose(actual, wanted, rtol=1e-9, atol=1e-9, equal_nan=True):
            return None
    return compiled


def _compiled_rollout_or_nan(compiled, X, U):
    """The compiled one-knot step at each row; NaN where ``math`` raises
    (there numpy, and so ``nominal_rollout``, gives inf or NaN)."""
    rows = []
    for z in np.hstack([X, U]).tolist():
        try:
            rows.append(compiled.step(z))
        except (ArithmeticError, ValueError):
            rows.append([np.nan] * X.shape[1])
    return np.array(rows)


def compiled_rollout(step, x, inputs):
    """States x_0 = x, x_{i+1} = ``step``(x_i, u_i) over the rows of
    ``inputs``, in Python floats; returns (K+1, n).

    Args:
        step: The compiled one-knot step of the list x + u.
        x: The initial state x_0, an n-vector.
        inputs: The inputs u_0..u_{K-1}, one per row (K, m).

    Raises:
        ArithmeticError, ValueError: where ``math`` raises (numpy would give
            inf or NaN).
    """
    states = [x.tolist()]
    for u in np.asarray(inputs, dtype=float).tolist():
        states.append(step(states[-1] + u))
    return np.array(states)


def rollout(compiled, dynamics, x, inputs):
    """States x_0 = x, x_{i+1} = f̄(x_i, u_i) over the rows of ``inputs``
    (K, m), by the compiled step where ``math`` evaluates it, else by
    ``dynamics`` in numpy; returns (K+1, n).

    Args:
        compiled: The model's :class:`SymbolicDerivatives`, or None.
        dynamics: f̄(x, u) in numpy.
        x: The initial state x_0, an n-vector.
        inputs: The inputs u_0..u_{K-1}, one per row (K, m).
    """
    states = [np.asarray(x, dtype=float)]
    if compiled is not None:
        try:
            return compiled_rollout(compiled.step.function, states[0], inputs)
        except (ArithmeticError, ValueError):
            pass  # math raises where numpy gives inf or NaN: step in numpy
    for u in inputs:
        states.append(dynamics(states[-1], u))
    return np.array(states)


def dynamics_batch(compiled, dynamics, X, U):
    """f̄ over the rows of X (K, n) and U (K, m): compiled and vectorized,
    else row by row; returns (K, n).

    Args:
        compiled: The model's :class:`SymbolicDerivatives`, or None.
        dynamics: f̄(x, u) of one knot.
        X: States, one per row (K, n).
        U: Inputs, one per row (K, m).
    """
    if compiled is not None:
        return compiled.dynamics(np.hstack([X, U]))
    return np.array([dynamics(x, u) for x, u in zip(X, U)])


def jacobians_batch(compiled, jacobians, X, U):
    """A (K, n, n) and B (K, n, m) over the rows of X and U: compiled and
    vectorized, else row by row.

    Args:
        compiled: The model's :class:`SymbolicDerivatives`, or None.
        jacobians: (A, B) of one knot (x, u).
        X: States, one per row (K, n).
        U: Inputs, one per row (K, m).
    """
    if compiled is not None:
        # np.concatenate is np.hstack's own work on 2-d rows, without its
        # overhead (a sample's condensed QP calls this once).
        J = compiled.jacobian(np.concatenate((X, U), axis=1))
        n = np.shape(X)[1]
        return J[:, :, :n], J[:, :, n:]
    pairs = [jacobians(x, u) for x, u in zip(X, U)]
    return np.array([a for a, _ in pairs]), np.array([b for _, b in pairs])


def compiled_linearization(compiled, X, U):
    """(f̄ (K, n), A (K, n, n), B (K, n, m)) over the rows of X and U, in one
    vectorized pass.

    Args:
        compiled: The model's :class:`SymbolicDerivatives`.
        X: States, one per row (K, n).
        U: Inputs, one per row (K, m).
    """
    L = compiled.linearization(np.hstack([X, U]))
    n = np.shape(X)[1]
    return L[:, :, 0], L[:, :, 1 : 1 + n], L[:, :, 1 + n :]


def central_difference_points(Z):
    """(steps, points) of central differences at each row of Z (K, d):
    steps h_j = ε^{1/3}·``max(1, |z_j|)`` (K, d), where truncation and
    rounding errors are both near ε^{2/3} ≈ 4e-11, and the 2·d·K points
    z ± h_j e_j (2·d·K, d), ordered (sign, j, knot).

    Args:
        Z: The points to differentiate at, one per row (K, d).
    """
    K, d = Z.shape
    steps = np.finfo(float).eps ** (1.0 / 3.0) * np.maximum(1.0, np.abs(Z))
    offsets = np.einsum("kj,jl->jkl", steps, np.eye(d))  # (d, K, d)
    return steps, np.concatenate([Z + offsets, Z - offsets]).reshape(2 * d * K, d)


def hessians_batch(compiled, jacobians_batch, X, U, weights):
    """Σ_k w_k ∇²f̄_k(x, u) at each row of X, U (K, n+m, n+m): exact from
    the compiled trace when it differentiates twice, else
    :func:`hessians_by_differences`.

    Args:
        compiled: The model's :class:`SymbolicDerivatives`, or None.
        jacobians_batch: (A, B) of rows of states and inputs, as
            ``nominal_jacobians_batch``.
        X: States, one per row (K, n).
        U: Inputs, one per row (K, m).
        weights: The weights of each knot's n components of f̄ (K, n).
    """
    X, U = np.atleast_2d(X).astype(float), np.atleast_2d(U).astype(float)
    W = np.atleast_2d(weights).astype(float)
    if compiled is not None and compiled.hessian is not None:
        return compiled.hessian(np.hstack([X, U, W]))
    return hessians_by_differences(jacobians_batch, X, U, W)


def hessians_by_differences(jacobians_batch, X, U, W):
    """Σ_k w_k ∇²f̄_k(x, u) at each row of X, U, by central differences of
    the Jacobians (:func:`central_difference_points`), all 2(n+m) perturbed
    knots in one batch call; returns (K, n+m, n+m), symmetric.

    Args:
        jacobians_batch: (A, B) of rows of states and inputs, as
            ``nominal_jacobians_batch``.
        X: States, one per row (K, n).
        U: Inputs, one per row (K, m).
        W: The weights of each knot's n components of f̄ (K, n).
    """
    K, n = X.shape
    Z = np.hstack([X, U])
    d = Z.shape[1]
    steps, Zs = central_difference_points(Z)
    A, B = jacobians_batch(Zs[:, :n], Zs[:, n:])
    J = np.concatenate([A, B], axis=2).reshape(2, d, K, n, d)
    # dJ[j, k] = ∂/∂z_j of the Jacobian at knot k: (n, d).
    dJ = (J[0] - J[1]) / (2.0 * steps.T[:, :, None, None])
    H = np.einsum("kr,jkrl->kjl", W, dJ)
    return 0.5 * (H + H.transpose(0, 2, 1))
