"""The robots an experiment's ``model`` section selects: the model and the
true plant each config makes, and the YAML that selects them."""

from types import SimpleNamespace

import numpy as np
import pytest

from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.robots import (
    ActuatorEffectsConfig,
    DrakeRobotConfig,
    QuadrotorConfig,
    SkidSteerConfig,
)
from drake_deepmpc.models.skid_steer import SkidSteerRobot
from drake_deepmpc.world.multibody_robot import MultibodyRobot
from drake_deepmpc.world.plant import DisturbanceJumpPlant


def test_the_skid_steer_has_no_plant_of_its_own_unless_h_jumps():
    config = SkidSteerConfig()
    assert config.make_plant(config.make_model()) is None
    config = SkidSteerConfig(disturbance_jump=[1.5, -0.5], disturbance_jump_sample=7)
    robot = config.make_model()
    plant = config.make_plant(robot)
    assert isinstance(plant, DisturbanceJumpPlant)
    assert plant.model is robot
    np.testing.assert_array_equal(plant.jump, [1.5, -0.5])
    assert plant.jump_sample == 7


def test_a_drake_robot_gets_the_configs_effects_masses_and_start():
    config = DrakeRobotConfig(
        file="package://drake/examples/multibody/cart_pole/cart_pole.sdf",
        initial_state=[0.3, 0.2, 0.0, 0.0],
        state_setpoint=[0.0, 0.0, 0.0, 0.0],
        actuator_effects=ActuatorEffectsConfig(viscous_friction=[2.0], bias=[1.0]),
        link_mass_scale={"Pole": 2.0},
    )
    # make_plant reads only the model's actuation scale S.
    model = SimpleNamespace(actuation_scale=np.array([4.0]))
    robot = config.make_plant(model)
    assert isinstance(robot, MultibodyRobot)
    assert robot is not config.make_plant(model)  # a fresh plant per loop
    context = robot.CreateDefaultContext()
    state, disturbance = (
        robot.GetOutputPort("state"),
        robot.GetOutputPort("disturbance"),
    )
    np.testing.assert_allclose(state.Eval(context), [0.3, 0.2, 0.0, 0.0])
    # h = S⁻¹ τ_d = (−2 ẋ + 1) / 4.
    robot.set_state(context, [0.3, 0.2, 0.5, 0.0])
    np.testing.assert_allclose(disturbance.Eval(context), [0.0], atol=1e-15)
    robot.set_state(context, [0.3, 0.2, -0.5, 0.0])
    np.testing.assert_allclose(disturbance.Eval(context), [0.5])
    pole = robot.plant().GetBodyByName("Pole")
    assert pole.default_mass() == 2.0  # the file's 1 kg, doubled


def test_the_skid_steers_model_is_the_robot_of_its_config():
    config = SkidSteerConfig(mass=20.0, disturbance_jump=[1.0, 1.0], input_lag=0.1)
    model = config.make_model()
    assert type(model) is SkidSteerRobot and model.config == config
    x = np.array([0.1, -0.2, 0.3, 0.4, -0.5])
    np.testing.assert_array_equal(
        model.nominal_dynamics(x, [1.0, 2.0]),
        SkidSteerRobot(mass=20.0).nominal_dynamics(x, [1.0, 2.0]),
    )


@pytest.mark.parametrize(
    ("section", "robot"),
    [
        ("{mass: 20.0, disturbance_jump: [1.0, 1.0], input_lag: 0.1}", SkidSteerConfig),
        ("!SkidSteerConfig {input_delay: 2}", SkidSteerConfig),
        ("!DrakeRobotConfig {actuator_effects: {bias: [0.5]}}", DrakeRobotConfig),
        (
            f"!QuadrotorConfig {{state_lower: {[-9.0] * 12}, "
            f"state_upper: {[9.0] * 12}}}",
            QuadrotorConfig,
        ),
    ],
)
def test_each_robot_section_is_read_as_before(tmp_path, section, robot):
    n = len(robot().initial_state)
    path = tmp_path / "robot.yaml"
    path.write_text(
        f"model: {section}\n"
        f"authority_estimation: {{initial_state_spread: {[0.1] * n}}}\n"
    )
    assert type(load_config(path).model) is robot


def test_a_robot_of_no_known_kind_is_refused_naming_the_robots(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text("model: !SkidSteerParameters {mass: 20.0}\n")
    with pytest.raises(ValueError, match="SkidSteerParameters.*DrakeRobotConfig"):
        load_config(path)
