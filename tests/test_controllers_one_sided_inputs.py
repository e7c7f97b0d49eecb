"""One-sided inputs: U = {input_lower <= u <= input_upper} per component,
through the models, the MPC's eq. (10) and Ū, the governor's U_r, the
monitor and the reports, with the paper's symmetric box left bit for bit."""

import matplotlib.pyplot as plt
import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PrismaticJoint, SpatialInertia
from pydrake.systems.primitives import LinearSystem

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import (
    replace,
)
from drake_deepmpc.controllers import (
    build_deep_mpc_controller,
    build_tube_mpc_controller,
)
from drake_deepmpc.experiments.authority_report import infeasible_report
from drake_deepmpc.experiments.config import ExperimentConfig
from drake_deepmpc.experiments.robots import DrakeRobotConfig
from drake_deepmpc.experiments.sweep import default_ua_grid
from drake_deepmpc.learning.disturbance_bounds import estimate_disturbance_bounds
from drake_deepmpc.models.control_affine import ControlAffineModel
from drake_deepmpc.models.drake_system import SystemModel
from drake_deepmpc.models.multibody import MultibodyPlantModel
from drake_deepmpc.planning import (
    InfeasibleReferenceError,
    ReferencePlanner,
    reduced_input_bounds,
    tightened_sets,
)
from drake_deepmpc.plotting import plot_inputs
from drake_deepmpc.systems.constraint_monitor import input_violation
from drake_deepmpc.systems.tracking_mpc import first_input_bounds
from tests.fixtures import (
    paper_controller,
    paper_governor,
    paper_learning,
    paper_mpc,
    reference_governor,
    tracking_mpc,
)

GRAVITY = 9.81
LOWER, UPPER = [-4.0, 0.0], [4.0, 20.0]


class PlanarThruster(ControlAffineModel):
    """A 1 kg mass in a vertical plane, x = [y, z, v_y, v_z]: a lateral force
    in [−4, 4] N and a thrust in [0, 20] N against gravity, hovering at u^s
    = [0, m·g]. h is a drag and a 1 N payload the model does not know."""

    def __init__(self, time_step=0.1, **kwargs):
        Ts = time_step
        self._A = np.block([[np.eye(2), Ts * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
        self._g = np.vstack([0.5 * Ts**2 * np.eye(2), Ts * np.eye(2)])
        self._drift = np.array([0.0, -0.5 * Ts**2 * GRAVITY, 0.0, -Ts * GRAVITY])
        box = {"input_lower": LOWER, "input_upper": UPPER}
        super().__init__(
            time_step=Ts,
            state_lower=[-2.0, -1.0, -2.0, -2.0],
            state_upper=[2.0, 3.0, 2.0, 2.0],
            # Rising at 1.5 m/s, 1.5 m above the set-point: braking needs
            # less thrust than hovering, never a negative one.
            initial_state=[-1.0, 2.0, 0.0, 1.5],
            state_setpoint=[0.0, 0.5, 0.0, 0.0],
            **(box | kwargs),
        )

    def f(self, x):
        return self._A @ x + self._drift

    def g(self, x):
        return self._g

    def h(self, x):
        return np.array([-0.3 * x[2], -1.0 - 0.3 * x[3]])


def _config(learning_authority=1.5):
    return paper_controller(
        learning_authority=learning_authority,
        mpc=paper_mpc(
            horizon=10,
            state_weights=[10.0, 10.0, 1.0, 1.0],
            input_weights=[0.01, 0.01],
            terminal_weights=[100.0] * 4,
        ),
        governor=paper_governor(horizon=30),
        learning=paper_learning(sgd_iterations=40, buffer_capacity=20),
    )


@pytest.fixture(scope="module")
def thruster():
    return PlanarThruster()


@pytest.fixture(scope="module")
def runs(thruster):
    config = _config()
    return {
        name: simulate(build_closed_loop(thruster, build(thruster, config)), 80)
        for name, build in [
            ("tube", build_tube_mpc_controller),
            ("deep", build_deep_mpc_controller),
        ]
    }


def test_the_model_exposes_its_box_and_the_derived_u_max(thruster):
    np.testing.assert_array_equal(thruster.input_lower, LOWER)
    np.testing.assert_array_equal(thruster.input_upper, UPPER)
    assert thruster.u_max == 20.0  # max_i max(|lower_i|, |upper_i|)
    assert thruster.input_half_width == 4.0  # the lateral range, 8 N wide
    np.testing.assert_allclose(thruster.input_setpoint, [0.0, GRAVITY])


def test_the_default_box_is_the_symmetric_u_max(robot):
    # The paper's robot passes u_max only: U = [−u_max, u_max] to the bit,
    # so the seeded draws and the bounds reproduce the symmetric code's.
    np.testing.assert_array_equal(robot.input_lower, [-10.0, -10.0])
    np.testing.assert_array_equal(robot.input_upper, [10.0, 10.0])
    assert robot.input_half_width == robot.u_max == 10.0


@pytest.mark.parametrize(
    "box, match",
    [
        ({"input_lower": [0.0, 0.0], "input_upper": None}, "input_upper is required"),
        ({"input_lower": None, "input_upper": [1.0, 1.0]}, "input_lower is required"),
        ({"input_lower": [0.0], "input_upper": [1.0, 1.0]}, "input_lower=.*2 finite"),
        (
            {"input_lower": [0.0, 0.0], "input_upper": [1.0, np.inf]},
            "input_upper=.*finite",
        ),
        (
            {"input_lower": [0.0, 1.0], "input_upper": [1.0, 1.0]},
            "input box U is empty",
        ),
        ({"input_lower": LOWER, "input_upper": UPPER, "u_max": 20.0}, "u_max=20.0 is"),
        ({"input_lower": None, "input_upper": None}, "u_max is required"),
    ],
)
def test_bad_bounds_are_named(box, match):
    with pytest.raises(ValueError, match=match):
        PlanarThruster(**box)


def test_u_max_must_be_positive_and_finite():
    for u_max in (0.0, -1.0, np.inf):
        with pytest.raises(ValueError, match=r"u_max=.*allowed: \(0, inf\)"):
            PlanarThruster(input_lower=None, input_upper=None, u_max=u_max)


def test_learning_authority_must_leave_half_the_narrowest_range(thruster):
    # 2·u^a_max < min(upper − lower) = 8: the lateral force, not u_max = 20.
    _config(3.99).validate(thruster)
    with pytest.raises(ValueError, match=r"learning_authority=4.0 .*\[0, 4\)"):
        _config(4.0).validate(thruster)
    with pytest.raises(ValueError, match="learning_authority"):
        build_tube_mpc_controller(thruster, _config(5.0))


def test_u_bar_is_the_box_shrunk_by_the_authority_per_component(thruster):
    mpc = tracking_mpc(thruster, _config(1.5))
    lower, upper = mpc.u_bar
    np.testing.assert_array_equal(lower, [-2.5, 1.5])
    np.testing.assert_array_equal(upper, [2.5, 18.5])
    for other, mine in zip(reduced_input_bounds(thruster, 1.5), mpc.u_bar):
        np.testing.assert_array_equal(other, mine)


def test_eq10_bounds_each_component_by_u_minus_ua(thruster):
    ua = np.array([0.5, -1.0])
    lower, upper = first_input_bounds(thruster, ua)
    np.testing.assert_array_equal(lower, [-4.5, 1.0])
    np.testing.assert_array_equal(upper, [3.5, 21.0])


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_an_unreachable_reference_saturates_at_eq10_and_u_bar(thruster, sign):
    # Only the input reference is weighted and it lies far outside U: u_{t|t}
    # stops on U − u^a (eq. 10), so u^a + u^m is on U's edge (a thrust of 0
    # exactly), and the later inputs on Ū (eq. 12).
    weights = paper_mpc(
        horizon=10,
        state_weights=[0.0] * 4,
        terminal_weights=[0.0] * 4,
        input_weights=[1.0, 1.0],
    )
    mpc = tracking_mpc(thruster, replace(_config(1.5), mpc=weights))
    x = thruster.initial_state
    ua = np.array([0.5, -1.0])
    step = mpc.solve(x, ua, np.tile(x, (11, 1)), np.full((10, 2), sign * 50.0))
    assert step.solved
    edge, bar_edge = (thruster.input_upper, mpc.u_bar[1])
    if sign < 0:
        edge, bar_edge = (thruster.input_lower, mpc.u_bar[0])
    np.testing.assert_allclose(step.control + ua, edge, atol=1e-6)
    np.testing.assert_allclose(step.inputs[1:], np.tile(bar_edge, (9, 1)), atol=1e-6)
    assert np.all(step.control + ua >= thruster.input_lower)


def test_u_r_shrinks_u_bar_about_its_centre(thruster):
    _, _, (u_lo, u_hi) = tightened_sets(thruster, _config(1.5))
    # Ū = [−2.5, 2.5] × [1.5, 18.5], centres 0 and 10, × 0.9.
    np.testing.assert_allclose(u_lo, [-2.25, 10.0 - 0.9 * 8.5])
    np.testing.assert_allclose(u_hi, [2.25, 10.0 + 0.9 * 8.5])


def test_the_paper_sets_are_the_symmetric_ones_to_the_bit(robot, controller_config):
    ua = controller_config.learning_authority
    lower, upper = reduced_input_bounds(robot, ua)
    np.testing.assert_array_equal(upper, np.full(2, 10.0 - ua))
    np.testing.assert_array_equal(lower, -upper)
    _, _, (u_lo, u_hi) = tightened_sets(robot, controller_config)
    np.testing.assert_array_equal(u_hi, np.full(2, 0.9 * (10.0 - ua)))
    np.testing.assert_array_equal(u_lo, -u_hi)
    learning_control = np.array([0.3, -0.45])
    lower0, upper0 = first_input_bounds(robot, learning_control)
    np.testing.assert_array_equal(lower0, -10.0 - learning_control)
    np.testing.assert_array_equal(upper0, 10.0 - learning_control)
    for u in np.random.default_rng(3).uniform(-12.0, 12.0, (50, 2)):
        expected = max(np.max(np.abs(u)) - robot.u_max, 0.0)
        assert input_violation(robot, u) == expected


def test_a_plan_stays_in_u_r_and_ends_on_the_hover_input(thruster):
    config = _config(1.5)
    plan = reference_governor(thruster, config).default_plan
    _, _, (u_lo, u_hi) = tightened_sets(thruster, config)
    assert np.all(plan.inputs >= u_lo - 1e-9) and np.all(plan.inputs <= u_hi + 1e-9)
    np.testing.assert_allclose(plan.inputs[-1], [0.0, GRAVITY])
    # The symmetric box of the same u_max would brake by pushing down.
    symmetric = PlanarThruster(input_lower=None, input_upper=None, u_max=20.0)
    assert np.min(reference_governor(symmetric, config).default_plan.inputs) < 0.0


def test_a_set_point_input_outside_u_r_is_named():
    # Ū's thrust [1, 10] shrinks to U_r = [1.45, 9.55] about 5.5: no hover.
    model = PlanarThruster(input_lower=LOWER, input_upper=[4.0, 11.0])
    with pytest.raises(
        ValueError,
        match=r"u\^s = \[0.0, 9.81\] \(in the model's input units\), outside "
        r"U_r = \[-2.7, 2.7\] × \[1.45, 9.55\]",
    ):
        ReferencePlanner(model, _config(1.0))


def test_a_target_whose_input_leaves_u_r_is_refused(thruster):
    # A spring on the lateral axis: holding y needs 2·y, and U_r allows 2.25.
    class Sprung(PlanarThruster):
        def f(self, x):
            return super().f(x) + self._g @ np.array([-2.0 * x[0], 0.0])

    model = Sprung()
    planner = ReferencePlanner(model, _config(1.5))
    planner.plan(model.initial_state, [0.5, 0.5, 0.0, 0.0])  # u^s_y = 1
    with pytest.raises(
        InfeasibleReferenceError,
        match=r"needs u\^s=\[3.0, 9.81\], outside U_r=\[-2.25, 2.25\]",
    ):
        planner.plan(model.initial_state, [1.5, 0.5, 0.0, 0.0])  # u^s_y = 3


def test_tube_and_deep_mpc_never_push_down_and_track(thruster, runs):
    for log in runs.values():
        u = log["control"]
        assert np.all(u[:, 1] >= 0.0)  # a thrust, at every sample
        assert np.all(u >= thruster.input_lower) and np.all(u <= thruster.input_upper)
        np.testing.assert_array_equal(log["constraint_diagnostics"][-1], 0.0)
    # Braking from 1.5 m/s upwards takes the thrust far below the hover
    # input, towards the bound.
    assert np.min(runs["tube"]["control"][:5, 1]) < 0.3 * GRAVITY
    # Tube MPC keeps the payload's offset; Deep MPC learns it away.
    errors = {
        name: np.abs(log.states[-1] - thruster.state_setpoint)[1]
        for name, log in runs.items()
    }
    assert errors["tube"] > 0.04 and errors["deep"] < 0.02


def test_the_monitor_measures_the_excursion_outside_each_bound(thruster):
    assert input_violation(thruster, [0.0, -0.25]) == 0.25
    assert input_violation(thruster, [4.5, 20.0]) == 0.5
    assert input_violation(thruster, [-4.0, 0.0]) == 0.0
    assert np.isnan(input_violation(thruster, [np.nan, 1.0]))


def test_the_sweep_grid_stays_below_half_the_narrowest_range(thruster):
    grid = default_ua_grid(thruster, algorithm1_value=5.0)
    assert grid[0] == 0.0 and max(grid) == pytest.approx(0.9 * 4.0)
    assert 0.6 in grid and 5.0 not in grid


def test_the_reports_and_the_plot_show_the_box(thruster):
    text = infeasible_report(thruster, 1.5, "no plan").warnings[0]
    assert "Ū = [-2.5, 2.5] × [1.5, 18.5] is left" in text
    figure = plot_inputs(thruster, {})
    for ax, lo, hi in zip(figure.axes, LOWER, UPPER):
        levels = sorted(line.get_ydata()[0] for line in ax.get_lines())
        assert levels == [lo, hi]
    plt.close(figure)


def _sliding_thruster(**kwargs):
    """A MultibodyPlant: a cart on a horizontal rail carrying a 1 kg mass on
    a vertical one, each joint with an actuator and no effort limit."""
    plant = MultibodyPlant(0.0)
    inertia = SpatialInertia.SolidSphereWithMass(1.0, 0.1)
    cart = plant.AddRigidBody("cart", inertia)
    mass = plant.AddRigidBody("mass", inertia)
    for name, parent, child, axis in [
        ("y", plant.world_frame(), cart.body_frame(), [1.0, 0.0, 0.0]),
        ("z", cart.body_frame(), mass.body_frame(), [0.0, 0.0, 1.0]),
    ]:
        joint = plant.AddJoint(PrismaticJoint(name, parent, child, axis))
        plant.AddJointActuator(name, joint)
    plant.Finalize()
    return MultibodyPlantModel(
        plant,
        time_step=0.1,
        initial_state=[0.0, 0.0, 0.0, 0.0],
        state_setpoint=[0.0, 0.0, 0.0, 0.0],
        state_lower=[-1.0] * 4,
        state_upper=[1.0] * 4,
        **kwargs,
    )


def test_a_multibody_box_is_given_in_newtons_and_scaled_into_u():
    model = _sliding_thruster(input_lower=[-5.0, 0.0], input_upper=[5.0, 20.0])
    # τ_max = [5, 20] (the plant has none): S = [0.25, 1], U in u's units.
    np.testing.assert_array_equal(model.actuation_scale, [0.25, 1.0])
    np.testing.assert_array_equal(model.input_lower, [-20.0, 0.0])
    np.testing.assert_array_equal(model.input_upper, [20.0, 20.0])
    assert model.u_max == 20.0
    np.testing.assert_array_equal(model.to_actuation(model.input_lower), [-5.0, 0.0])
    np.testing.assert_allclose(model.input_setpoint, [0.0, GRAVITY])  # hover


def test_a_multibody_box_must_lie_inside_the_effort_limits():
    box = {"input_lower": [-5.0, 0.0], "input_upper": [5.0, 20.0]}
    _sliding_thruster(effort_limits=[5.0, 20.0], **box)
    with pytest.raises(ValueError, match=r"input_lower=.*outside the effort limits"):
        _sliding_thruster(effort_limits=[5.0, 10.0], **box)
    with pytest.raises(ValueError, match="input_upper is required"):
        _sliding_thruster(input_lower=[-5.0, 0.0])
    with pytest.raises(ValueError, match="plant effort limits"):
        _sliding_thruster()  # no limit and no box: U would be unbounded


def test_multibody_effort_limits_stay_the_symmetric_default():
    model = _sliding_thruster(effort_limits=[5.0, 20.0])
    np.testing.assert_array_equal(model.input_lower, [-20.0, -20.0])
    np.testing.assert_array_equal(model.input_upper, [20.0, 20.0])
    np.testing.assert_array_equal(model.actuation_scale, [0.25, 1.0])


def test_a_system_model_box_is_given_in_the_systems_units():
    system = LinearSystem(
        [[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), np.zeros((2, 1))
    )
    common = dict(
        state_lower=[-1.0, -1.0],
        state_upper=[1.0, 1.0],
        initial_state=[0.0, 0.0],
        state_setpoint=[0.0, 0.0],
        time_step=0.1,
        actuation_scale=[2.0],
    )
    model = SystemModel(system, input_lower=[0.0], input_upper=[4.0], **common)
    np.testing.assert_array_equal(model.input_lower, [0.0])
    np.testing.assert_array_equal(model.input_upper, [2.0])  # τ = 2 u ≤ 4
    with pytest.raises(ValueError, match="u_max=2.0 is given with input_lower"):
        SystemModel(system, u_max=2.0, input_lower=[0.0], input_upper=[4.0], **common)
    with pytest.raises(ValueError, match=r"actuation_scale=\[0.0\] is invalid"):
        SystemModel(
            system,
            input_lower=[0.0],
            input_upper=[4.0],
            **common | {"actuation_scale": [0.0]},
        )


def _robot(**fields):
    return DrakeRobotConfig(
        initial_state=[0.0, 0.0],
        state_setpoint=[0.0, 0.0],
        state_lower=[-1.0, -2.0],
        state_upper=[1.0, 2.0],
        **fields,
    )


def test_a_robot_config_takes_a_box_in_newton_metres():
    model = _robot(input_lower=[-1.0], input_upper=[3.0]).make_model()
    np.testing.assert_array_equal(model.input_lower, [-1.0])
    np.testing.assert_array_equal(model.input_upper, [3.0])
    assert model.u_max == 3.0


@pytest.mark.parametrize(
    "fields, match",
    [
        ({"input_lower": [0.0]}, "model.input_upper"),
        ({"input_lower": [0.0], "input_upper": [np.inf]}, "model.input_upper"),
        ({"input_lower": [1.0], "input_upper": [1.0]}, "model.input_lower"),
    ],
)
def test_robot_config_box_errors_name_the_field(fields, match):
    with pytest.raises(ValueError, match=match):
        _robot(**fields).validate()


def test_a_robot_box_loads_from_yaml():
    text = (
        "model: !DrakeRobotConfig {file: package://drake/examples/pendulum/"
        "Pendulum.urdf, initial_state: [0, 0], state_setpoint: [0, 0], "
        "input_lower: [0], input_upper: [2]}\n"
        "authority_estimation: {initial_state_spread: [0.1, 0.1]}"
    )
    config = yaml_load_typed(schema=ExperimentConfig, data=text)
    config.validate()
    assert (config.model.input_lower, config.model.input_upper) == ([0.0], [2.0])


def test_algorithm1_refuses_inputs_outside_the_box_per_component():
    model = PlanarThruster()
    states = np.tile(model.state_setpoint, (2, 1))
    # A negative thrust is outside [0, 20] though |−0.5| < u_max = 20.
    with pytest.raises(
        ValueError, match=r"inputs\[0\]\[1\] = -0.5 is outside U's \[0, 20\]"
    ):
        estimate_disturbance_bounds((states, np.array([[0.0, -0.5]])), model)
    estimate_disturbance_bounds((states, np.array([[-4.0, 0.0]])), model)
