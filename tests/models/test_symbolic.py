"""A user's model gets compiled symbolic derivatives, equal to autodiff's."""

import pickle

import numpy as np
import pytest

from drake_deepmpc.models.control_affine import ControlAffineModel
from drake_deepmpc.models.derivatives import (
    autodiff_jacobians,
    hessians_by_differences,
)
from drake_deepmpc.models.skid_steer import SkidSteerRobot
from drake_deepmpc.models.symbolic import SymbolicDerivatives


def _autodiff(model, x, u):
    """(A, B) of ``model`` at (x, u) by Drake's autodiff."""
    return autodiff_jacobians(model.nominal_dynamics, model.num_states, x, u)


class _Arm(ControlAffineModel):
    """Three states, two inputs, most of numpy's functions, and a g that
    depends on the state."""

    def __init__(self):
        super().__init__(
            time_step=0.05,
            state_lower=[-2.0, -2.0, -1.0],
            state_upper=[2.0, 2.0, 1.0],
            u_max=3.0,
            initial_state=[0.5, 0.0, 0.0],
            state_setpoint=[0.0, 0.0, 0.0],
        )

    def f(self, x):
        a, b, c = x
        return np.array(
            [
                a + 0.05 * b * np.cos(a) - 0.01 * np.tanh(c) ** 3,
                b - 0.05 * np.sin(a) / (2.0 + np.cos(b)) + 0.01 * np.arctan2(c, 1.5),
                c + 0.02 * (np.sqrt(1.0 + a**2) - 1.0) * np.exp(-(b**2)),
            ]
        )

    def g(self, x):
        return np.array(
            [[0.0, 0.0], [0.05 / (1.0 + x[2] ** 2), 0.0], [0.01 * np.abs(x[0]), 0.05]]
        )


class _Smooth(_Arm):
    """_Arm without |x_0|, so that Drake differentiates it twice."""

    def g(self, x):
        return np.array(
            [[0.0, 0.0], [0.05 / (1.0 + x[2] ** 2), 0.0], [0.01 * x[0] ** 2, 0.05]]
        )


class _Branching(_Arm):
    """Traces to a Formula in a Python ``if``: it keeps autodiff."""

    def f(self, x):
        y = super().f(x)
        return y if x[0] > 0 else 1.0 * y


class _SingularAt(ControlAffineModel):
    """sqrt(2 + x_1): ∂/∂x_0 is structurally zero, but Drake's derivative
    carries 0 / (2 sqrt(2 + x_1)), which is 0/0 at x_1 = −2."""

    def __init__(self):
        super().__init__(
            time_step=0.1,
            state_lower=[-3.0, -2.0],
            state_upper=[3.0, 3.0],
            u_max=1.0,
            initial_state=[0.0, 0.0],
            state_setpoint=[0.0, 0.0],
            input_setpoint=[0.0],
        )

    def f(self, x):
        return np.array([x[0], x[1] + 0.1 * (np.sqrt(2.0 + x[1]) - np.sqrt(2.0))])

    def g(self, x):
        return np.array([[0.0], [0.1]])


def _samples(model, rng, count=12):
    X = rng.uniform(model.state_lower, model.state_upper, (count, model.num_states))
    U = rng.uniform(-model.u_max, model.u_max, (count, model.num_inputs))
    return X, U


def test_a_user_model_traces_and_equals_autodiff(rng):
    model = _Arm()
    assert model.derivatives == "symbolic"
    X, U = _samples(model, rng)
    A, B = model.nominal_jacobians_batch(X, U)
    for k, (x, u) in enumerate(zip(X, U)):
        A_ad, B_ad = _autodiff(model, x, u)
        np.testing.assert_allclose(A[k], A_ad, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(B[k], B_ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(
        model.nominal_dynamics_batch(X, U),
        [model.nominal_dynamics(x, u) for x, u in zip(X, U)],
        rtol=1e-14,
        atol=1e-15,
    )
    single = model.nominal_jacobians(X[0], U[0])
    np.testing.assert_array_equal(single[0], A[0])


def test_the_rollout_steps_the_same_model(rng):
    model = _Arm()
    X, U = _samples(model, rng)
    states = model.nominal_rollout(X[0], U)
    assert states.shape == (U.shape[0] + 1, 3)
    x = X[0]
    for k, u in enumerate(U):
        x = model.nominal_dynamics(x, u)
        np.testing.assert_allclose(states[k + 1], x, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("model_type, compiled", [(_Smooth, True), (_Arm, False)])
def test_hessians_are_second_derivatives(rng, model_type, compiled):
    # Compiled where Drake differentiates twice; central differences of the
    # compiled Jacobian where it does not (the NaN it puts at |x|'s kink).
    model = model_type()
    assert (SymbolicDerivatives.of_model(model).hessian is not None) == compiled
    X, U = _samples(model, rng, count=5)
    W = rng.normal(size=(5, 3))
    H = model.nominal_hessians_batch(X, U, W)
    np.testing.assert_array_equal(H, H.transpose(0, 2, 1))
    by_differences = hessians_by_differences(model.nominal_jacobians_batch, X, U, W)
    assert np.array_equal(H, by_differences) != compiled
    # Central differences of the autodiff Jacobians.
    step = 1e-6
    for k, (x, u, w) in enumerate(zip(X, U, W)):
        z = np.concatenate([x, u])
        columns = []
        for j in range(z.size):
            e = np.zeros(z.size)
            e[j] = step
            up = np.hstack(_autodiff(model, (z + e)[:3], (z + e)[3:]))
            down = np.hstack(_autodiff(model, (z - e)[:3], (z - e)[3:]))
            columns.append(w @ (up - down) / (2 * step))
        np.testing.assert_allclose(H[k], np.array(columns).T, atol=1e-7)


def test_a_structurally_zero_derivative_stays_zero_where_others_are_singular():
    model = _SingularAt()
    assert model.derivatives == "symbolic"
    with np.errstate(divide="ignore"):  # ∂/∂x_1 is infinite there
        A, _ = model.nominal_jacobians_batch(np.array([[0.5, -2.0]]), np.zeros((1, 1)))
    assert A[0, 1, 0] == 0.0  # not 0/0
    assert A[0, 0, 0] == 1.0 and np.isinf(A[0, 1, 1])


def test_at_a_kink_the_derivative_is_autodiffs_one_sided_value():
    # d|x_0|/dx_0 at 0: Drake's symbolic derivative is NaN there.
    model = _Arm()
    x, u = np.array([0.0, 0.3, 0.2]), np.array([1.0, -1.0])
    A, B = model.nominal_jacobians(x, u)
    A_ad, B_ad = _autodiff(model, x, u)
    np.testing.assert_allclose(A, A_ad, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(B, B_ad, rtol=1e-12, atol=1e-15)


def test_a_model_that_does_not_trace_keeps_autodiff(rng):
    model = _Branching()
    assert model.derivatives == "autodiff"
    X, U = _samples(model, rng, count=3)
    A, _ = model.nominal_jacobians_batch(X, U)
    np.testing.assert_allclose(A[1], _autodiff(_Arm(), X[1], U[1])[0])


def test_a_model_with_its_own_jacobians_is_not_traced(rng):
    class _OwnJacobians(_Arm):
        def nominal_jacobians(self, x, u):
            return _autodiff(self, x, u)

    model = _OwnJacobians()
    assert model.derivatives == "subclass"
    X, U = _samples(model, rng, count=2)
    A, _ = model.nominal_jacobians_batch(X, U)
    np.testing.assert_array_equal(A[1], _autodiff(model, X[1], U[1])[0])


def test_the_skid_steer_is_traced_as_a_user_model_is():
    assert SkidSteerRobot().derivatives == "symbolic"


def test_compiled_derivatives_pickle(rng):
    model = _Arm()
    copy = pickle.loads(pickle.dumps(model))
    assert copy.derivatives == "symbolic"
    X, U = _samples(model, rng, count=4)
    np.testing.assert_array_equal(
        copy.nominal_jacobians_batch(X, U)[0], model.nominal_jacobians_batch(X, U)[0]
    )


def test_an_untraceable_function_is_refused_by_name():
    class _Floor(_Arm):
        def f(self, x):
            return super().f(x) + 0.0 * np.floor(x[0])

    # floor traces (and compiles); an uninterpreted construct would not.
    assert _Floor().derivatives == "symbolic"
    with pytest.raises(ValueError, match="does not trace"):
        SymbolicDerivatives.of_model(_Branching())


def test_the_linearization_is_the_dynamics_and_the_jacobians(rng):
    for model in (_Arm(), SkidSteerRobot()):
        X, U = _samples(model, rng, count=6)
        F, A, B = model.nominal_linearization_batch(X, U)
        A_, B_ = model.nominal_jacobians_batch(X, U)
        np.testing.assert_allclose(F, model.nominal_dynamics_batch(X, U), rtol=1e-15)
        np.testing.assert_allclose(A, A_, rtol=1e-15)
        np.testing.assert_array_equal(B, B_)
        # One pass shares the subexpressions and changes no bit.
        np.testing.assert_array_equal(F, model.nominal_dynamics_batch(X, U))
        np.testing.assert_array_equal(A, A_)


def test_the_linearization_follows_a_subclass_s_own_batches(rng):
    class _OwnBatches(_Arm):
        def nominal_jacobians_batch(self, X, U):
            A, B = super().nominal_jacobians_batch(X, U)
            return 2.0 * A, B

    model = _OwnBatches()
    X, U = _samples(model, rng, count=3)
    _, A, _ = model.nominal_linearization_batch(X, U)
    np.testing.assert_array_equal(A, model.nominal_jacobians_batch(X, U)[0])
