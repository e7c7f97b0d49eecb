"""First-order optimality of an input-box problem, checked from outside the
solver: at a minimizer u* of J(u) over l <= u <= ū each component of ∇J(u*)
is zero where u* is inside its bounds, >= 0 at a lower bound and <= 0 at an
upper one. A solver that solves without the bounds and clips its answer
into them misses it wherever a bound that binds moves the free inputs."""

import numpy as np


def push_onto_bounds(input_reference, rng, count=3, by=40.0):
    """The input reference with ``count`` entries moved ``by`` beyond U, so
    that their bounds bind and move the free inputs."""
    ur = np.array(input_reference, dtype=float)
    stages = rng.choice(ur.shape[0], size=count, replace=False)
    ur[stages, rng.integers(0, ur.shape[1], size=count)] += by * rng.choice(
        [-1.0, 1.0], size=count
    )
    return ur


def input_box(mpc, ua):
    """The input box of eqs. (10) and (12), per input of ``mpc``'s horizon."""
    from drake_deepmpc.systems.tracking_mpc import first_input_bounds

    first = first_input_bounds(mpc.model, ua)
    rest = [np.tile(bound, (mpc.horizon - 1, 1)) for bound in mpc.u_bar]
    return tuple(np.vstack([f, r]) for f, r in zip(first, rest))


def linearized_rollout(model, x0, guess, inputs):
    """x_0 = x0, x_{i+1} = f̄(x̄_i, ū_i) + A_i (x_i − x̄_i) + B_i (u_i − ū_i):
    the states of the QP linearized about ``guess`` = (X̄, Ū)."""
    X, U = guess
    F, A, B = model.nominal_linearization_batch(X[:-1], U)
    states = [np.asarray(x0, dtype=float)]
    for i, u in enumerate(inputs):
        states.append(F[i] + A[i] @ (states[-1] - X[i]) + B[i] @ (u - U[i]))
    return np.array(states)


def nonlinear_rollout(model, x0, inputs):
    """x_0 = x0, x_{i+1} = f̄(x_i, u_i): the states of the NLP."""
    states = [np.asarray(x0, dtype=float)]
    for u in inputs:
        states.append(model.nominal_dynamics(states[-1], u))
    return np.array(states)


def tracking_cost(program, states, inputs):
    """Σ_i ||x_i − x^r_i||²_{W_i} + ||u_i − u^r_i||²_R with the weights and
    references ``program`` (any trajectory program) was given."""
    dx = states - program.data.state_reference
    du = inputs - program.data.input_reference
    return float(
        np.einsum("ij,ijk,ik->", dx, program._state_weights, dx)
        + np.einsum("ij,jk,ik->", du, program._input_weight, du)
    )


def gradient(J, inputs, step):
    """∇J by central differences (exact for a quadratic up to rounding)."""
    inputs = np.asarray(inputs, dtype=float)
    flat = inputs.ravel()
    out = np.zeros(flat.size)
    for k in range(flat.size):
        up, down = flat.copy(), flat.copy()
        up[k] += step
        down[k] -= step
        out[k] = (J(up.reshape(inputs.shape)) - J(down.reshape(inputs.shape))) / (
            2 * step
        )
    return out.reshape(inputs.shape)


def assert_kkt(J, inputs, lower, upper, *, step, atol, bound_tol=1e-9):
    """Asserts the first-order conditions of min J over the box [lower,
    upper] (arrays of the inputs' shape) at ``inputs``, with some bound
    active and some input free, and returns ∇J.

    Args:
        atol: the tolerance on ∇J's components (after scaling by
            max(1, ||∇J||_inf), so that it is relative for large costs).
        bound_tol: how close to a bound counts as on it.
    """
    inputs = np.asarray(inputs, dtype=float)
    assert np.all(inputs >= lower - bound_tol) and np.all(inputs <= upper + bound_tol)
    at_lower = inputs <= lower + bound_tol
    at_upper = inputs >= upper - bound_tol
    free = ~(at_lower | at_upper)
    assert (at_lower | at_upper).any(), "no bound is active: the case tests nothing"
    assert free.any(), "every input is on a bound: the case tests no coupling"
    grad = gradient(J, inputs, step)
    scale = max(1.0, float(np.max(np.abs(grad[at_lower | at_upper]), initial=0.0)))
    tol = atol * scale
    np.testing.assert_allclose(grad[free], 0.0, rtol=0, atol=tol)
    assert np.all(grad[at_lower] >= -tol), grad[at_lower]
    assert np.all(grad[at_upper] <= tol), grad[at_upper]
    return grad
