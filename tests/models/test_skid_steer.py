import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.models.control_affine import ControlAffineModel
from drake_deepmpc.models.derivatives import autodiff_jacobians
from drake_deepmpc.models.skid_steer import SkidSteerParameters, SkidSteerRobot
from drake_deepmpc.world.plant import ControlAffinePlant
from tests.fixtures import paper_controller, paper_mpc


def _autodiff(model, x, u):
    """(A, B) of ``model`` at (x, u) by Drake's autodiff."""
    return autodiff_jacobians(model.nominal_dynamics, model.num_states, x, u)


def test_one_step_matches_eq18_by_hand(robot):
    s = np.array([-1.0, -0.25, np.pi / 4, 0.0, -np.pi / 8])
    u = np.array([3.0, -2.0])
    M, inertia, b, vr, Ts = 15.0, 0.1, 0.1, 0.8, 0.05
    x, y, th, v, om = s
    R = np.array(
        [
            -2 * np.cos(th) + om * y - v * th + om,
            2 * (1 - np.sin(th)) + x * v - y - 0.5 * y**2,
        ]
    )
    F = u - R  # u + h with h = -R
    expected = s + Ts * np.array(
        [
            (v + vr) * np.cos(th),
            (v + vr) * np.sin(th),
            om,
            (F[0] + F[1]) / M,
            (-F[0] + F[1]) * b / inertia,
        ]
    )
    np.testing.assert_allclose(robot.true_dynamics(s, u), expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(robot.h(s), -R)


def test_paper_constants(robot):
    assert robot.num_states == 5 and robot.num_inputs == 2
    assert robot.u_max == 10.0 and robot.time_step == 0.05
    np.testing.assert_allclose(robot.state_lower, [-2, -0.5, -np.pi / 2, -1.5, -3])
    np.testing.assert_allclose(robot.state_upper, [1, 0.5, np.pi / 2, 1.5, 3])
    np.testing.assert_allclose(robot.state_setpoint, [0, 0, 0, -0.8, 0])
    np.testing.assert_allclose(robot.input_setpoint, [0, 0])
    np.testing.assert_allclose(
        robot.g(robot.initial_state),
        0.05 * np.array([[0, 0], [0, 0], [0, 0], [1 / 15, 1 / 15], [-1, 1]]),
    )


def test_the_skid_steer_is_built_from_its_config():
    config = SkidSteerParameters(
        mass=20.0,
        inertia=0.2,
        wheel_distance=0.15,
        reference_speed=0.5,
        time_step=0.1,
        force_max=8.0,
        disturbance_scale=2.0,
    )
    robot = SkidSteerRobot(config)
    np.testing.assert_allclose(
        robot.g(robot.initial_state),
        0.1 * np.array([[0, 0], [0, 0], [0, 0], [1 / 20, 1 / 20], [-0.75, 0.75]]),
    )
    assert (robot.time_step, robot.u_max) == (0.1, 8.0)
    np.testing.assert_array_equal(robot.state_setpoint, [0, 0, 0, -0.5, 0])
    x = np.array([0.1, -0.2, 0.3, 0.4, -0.5])
    np.testing.assert_allclose(robot.h(x), -2.0 * robot.rolling_resistance(x))
    np.testing.assert_allclose(
        robot.f(x)[:2], x[:2] + 0.1 * 0.9 * np.array([np.cos(0.3), np.sin(0.3)])
    )
    # Keywords replace the config's fields; the robot keeps its own copy.
    moved = SkidSteerRobot(config, initial_state=[0.0, 0.1, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(moved.initial_state, [0.0, 0.1, 0.0, 0.0, 0.0])
    assert moved.u_max == 8.0
    config.state_upper[0] = 5.0
    assert robot.config.state_upper[0] == 1.0
    with pytest.raises(TypeError, match="wheel_radius"):
        SkidSteerRobot(wheel_radius=0.1)


def test_skid_steer_jacobians_are_the_closed_form_and_autodiff(robot, rng):
    assert robot.derivatives == "symbolic"
    X = rng.uniform(robot.state_lower, robot.state_upper, size=(8, 5))
    U = rng.uniform(-10, 10, size=(8, 2))
    A, B = robot.nominal_jacobians_batch(X, U)
    Ts, theta, speed = 0.05, X[:, 2], X[:, 3] + 0.8
    # Only x and y depend on the state nonlinearly: Ts·(v + v_r)·(cos θ, sin θ).
    expected = np.tile(np.eye(5), (8, 1, 1))
    expected[:, 2, 4] = Ts
    expected[:, 0, 2], expected[:, 0, 3] = (
        -Ts * speed * np.sin(theta),
        Ts * np.cos(theta),
    )
    expected[:, 1, 2], expected[:, 1, 3] = (
        Ts * speed * np.cos(theta),
        Ts * np.sin(theta),
    )
    np.testing.assert_allclose(A, expected, rtol=1e-15, atol=1e-17)
    for k in range(8):
        A_ad, B_ad = _autodiff(robot, X[k], U[k])
        np.testing.assert_allclose(A[k], A_ad, atol=1e-14)
        np.testing.assert_allclose(B[k], B_ad, atol=1e-14)
    np.testing.assert_allclose(
        robot.nominal_dynamics_batch(X, U),
        [robot.nominal_dynamics(x, u) for x, u in zip(X, U)],
        atol=1e-14,
    )


def test_pseudo_inverse_recovers_matched_input(robot, rng):
    x = rng.uniform(robot.state_lower, robot.state_upper)
    w = rng.normal(size=2)
    np.testing.assert_allclose(robot.g_pinv(x) @ (robot.g(x) @ w), w, atol=1e-12)


class _UnitBoxModel(ControlAffineModel):
    """Two states in X = [−1, 1]², one input, x_0 = (0.5, 0), x^s = 0."""

    def __init__(self):
        super().__init__(
            time_step=0.1,
            state_lower=[-1, -1],
            state_upper=[1, 1],
            u_max=1.0,
            initial_state=[0.5, 0],
            state_setpoint=[0, 0],
        )


class _Pendulum(_UnitBoxModel):
    def __init__(self, g_matrix):
        self._gm = np.asarray(g_matrix, float)
        super().__init__()

    def f(self, x):
        return np.array([x[0] + 0.1 * x[1], x[1] - 0.1 * np.sin(x[0])])

    def g(self, x):
        return self._gm

    def h(self, x):
        return np.array([0.1 * x[0]])


def test_user_model_gets_autodiff_jacobians_and_equilibrium_input():
    model = _Pendulum([[0.0], [0.1]])
    A, B = model.nominal_jacobians(np.array([0.2, 0.0]), np.array([0.0]))
    np.testing.assert_allclose(A, [[1, 0.1], [-0.1 * np.cos(0.2), 1]])
    np.testing.assert_allclose(B, [[0], [0.1]])
    np.testing.assert_allclose(model.input_setpoint, [0.0])


def test_not_left_invertible_is_rejected():
    with pytest.raises(ValueError, match="not left-invertible"):
        _Pendulum([[0.0], [0.0]])


def test_bad_model_parameters_are_rejected():
    with pytest.raises(ValueError, match="mass"):
        SkidSteerRobot(mass=0.0)
    with pytest.raises(ValueError, match="initial_state"):
        SkidSteerRobot(initial_state=[0, 0, 0])
    with pytest.raises(ValueError, match="box X is empty"):
        SkidSteerRobot(state_lower=[1, 0, 0, 0, 0], state_upper=[0, 1, 1, 1, 1])


def test_state_violation(robot):
    assert robot.state_violation(robot.initial_state) == 0.0
    x = robot.state_setpoint.copy()
    x[1] = 0.75
    assert robot.state_violation(x) == pytest.approx(0.25)


class _Shaped(_UnitBoxModel):
    """A double integrator whose f, g or h returns the shape it is given."""

    def __init__(self, f_shape=(2,), g_shape=(2, 1), h_shape=None):
        self._shapes = f_shape, g_shape, h_shape
        super().__init__()

    def f(self, x):
        A = np.array([[1.0, 0.1], [0.0, 1.0]])
        return np.resize(A @ x, self._shapes[0])

    def g(self, x):
        return np.resize([0.0, 0.1], self._shapes[1])


class _ShapedWithH(_Shaped):
    def h(self, x):
        return np.resize(0.1 * x[0], self._shapes[2])


def test_a_model_without_h_is_accepted_and_only_the_plant_needs_h():
    model = _Shaped()
    assert not model.has_h and model.num_inputs == 1
    with pytest.raises(NotImplementedError, match="_Shaped does not define h"):
        model.true_dynamics(model.initial_state, [0.0])
    with pytest.raises(ValueError, match="_Shaped does not define h"):
        ControlAffinePlant(model)
    assert _ShapedWithH(h_shape=(1,)).has_h


@pytest.mark.parametrize(
    "shapes, message",
    [
        # Broadcasting would pass the equilibrium check at x^s = 0.
        (dict(f_shape=(1,)), r"f\(x\) returns shape \(1,\) at x\^s; expected \(2,\)"),
        (dict(f_shape=(2, 1)), r"f\(x\) returns shape \(2, 1\) .* expected \(2,\)"),
        (dict(g_shape=(2,)), r"g\(x\) returns shape \(2,\) .* expected \(2, m\)"),
        (dict(g_shape=(3, 1)), r"g\(x\) returns shape \(3, 1\) .* expected \(2, m\)"),
        (dict(h_shape=(2,)), r"h\(x\) returns shape \(2,\) .* expected \(1,\)"),
        (dict(h_shape=()), r"h\(x\) returns shape \(\) .* expected \(1,\)"),
    ],
)
def test_wrong_shapes_of_f_g_h_are_rejected(shapes, message):
    with pytest.raises(ValueError, match=message):
        _ShapedWithH(**{"h_shape": (1,), **shapes})


def test_a_controller_runs_on_a_model_without_h():
    model = _Shaped()
    config = paper_controller(
        learning_authority=0.2,
        mpc=paper_mpc(
            state_weights=[1.0, 0.1], input_weights=[0.1], terminal_weights=[1e3] * 2
        ),
    )
    controller = build_deep_mpc_controller(model, config)
    context = controller.CreateDefaultContext()
    controller.get_input_port_state().FixValue(context, model.initial_state)
    simulator = Simulator(controller, context)
    simulator.Initialize()
    simulator.AdvanceTo(2.5 * model.time_step)
    u = controller.get_output_port_control().Eval(context)
    assert u.shape == (1,) and np.abs(u[0]) <= model.u_max


class _ZeroStepModel(ControlAffineModel):
    def __init__(self, time_step):
        super().__init__(
            time_step=time_step,
            state_lower=[-1],
            state_upper=[1],
            u_max=1.0,
            initial_state=[0.5],
            state_setpoint=[0],
        )

    def f(self, x):
        return x

    def g(self, x):
        return np.array([[1.0]])


@pytest.mark.parametrize("time_step", [-0.05, 0.0])
def test_a_bad_time_step_names_the_model_and_the_range(time_step):
    with pytest.raises(
        ValueError, match=r"time_step=.* is invalid for the model _ZeroStepModel; "
        r"allowed: \(0, inf\)"
    ):  # fmt: skip
        _ZeroStepModel(time_step)
