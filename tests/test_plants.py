"""make_plant: the true plant an experiment's ``model`` section describes."""

from types import SimpleNamespace

import numpy as np

from drake_deepmpc.experiments.robots import DrakeRobotConfig
from drake_deepmpc.models.skid_steer import SkidSteerConfig, make_skid_steer
from drake_deepmpc.world.actuator_effects import ActuatorEffectsConfig
from drake_deepmpc.world.multibody_robot import MultibodyRobot
from drake_deepmpc.world.plant import DisturbanceJumpPlant
from drake_deepmpc.world.plants import make_plant


def test_the_skid_steer_has_no_plant_of_its_own_unless_h_jumps():
    config = SkidSteerConfig()
    assert make_plant(config, make_skid_steer(config)) is None
    config = SkidSteerConfig(disturbance_jump=[1.5, -0.5], disturbance_jump_sample=7)
    robot = make_skid_steer(config)
    plant = make_plant(config, robot)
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
    robot = make_plant(config, model)
    assert isinstance(robot, MultibodyRobot)
    assert robot is not make_plant(config, model)  # a fresh plant per loop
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
