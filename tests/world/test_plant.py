import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_deepmpc.experiments.robots import SkidSteerConfig
from drake_deepmpc.models.skid_steer import SkidSteerRobot
from drake_deepmpc.world.plant import ControlAffinePlant, DisturbanceJumpPlant


def test_ports_and_no_feedthrough(robot):
    plant = ControlAffinePlant(robot)
    assert plant.get_input_port(0).get_name() == "control"
    assert plant.GetOutputPort("state").size() == 5
    assert plant.GetOutputPort("disturbance").size() == 2
    assert not plant.HasAnyDirectFeedthrough()


def test_periodic_update_applies_eq1(robot):
    plant = ControlAffinePlant(robot)
    context = plant.CreateDefaultContext()
    u = np.array([1.5, -0.5])
    plant.get_input_port(0).FixValue(context, u)
    np.testing.assert_array_equal(
        plant.GetOutputPort("state").Eval(context), robot.initial_state
    )
    np.testing.assert_allclose(
        plant.GetOutputPort("disturbance").Eval(context), robot.h(robot.initial_state)
    )
    simulator = Simulator(plant, context)
    simulator.AdvanceTo(1.5 * robot.time_step)  # two updates: t = 0 and Ts
    x1 = robot.true_dynamics(robot.initial_state, u)
    x2 = robot.true_dynamics(x1, u)
    np.testing.assert_allclose(
        context.get_discrete_state_vector().CopyToVector(), x2, atol=1e-15
    )


def _states(plant, u, samples):
    """x_0..x_samples of ``plant`` under a constant u."""
    context = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(context, u)
    simulator = Simulator(plant, context)
    states = [context.get_discrete_state_vector().CopyToVector()]
    for k in range(samples):
        simulator.AdvanceTo((k + 0.5) * plant.model.time_step)
        states.append(context.get_discrete_state_vector().CopyToVector())
    return np.array(states), context


def test_default_skid_steer_keeps_the_papers_h(rng):
    config = SkidSteerConfig()
    robot = config.make_model()
    for x in rng.uniform(-1, 1, size=(20, 5)):
        np.testing.assert_array_equal(robot.h(x), -robot.rolling_resistance(x))
    assert config.make_plant(robot) is None


def test_fast_varying_disturbance_is_opposite_on_the_tracks(rng):
    config = SkidSteerConfig(
        disturbance_sine_amplitude=1.5, disturbance_sine_frequency=12.0
    )
    robot, paper = config.make_model(), SkidSteerRobot()
    for x in rng.uniform(-1, 1, size=(20, 5)):
        wave = 1.5 * np.sin(12.0 * x[0])
        np.testing.assert_allclose(robot.h(x) - paper.h(x), [wave, -wave], atol=1e-14)
    u = np.array([1.0, 2.0])
    states, _ = _states(ControlAffinePlant(robot), u, 3)
    for x, x_next in zip(states[:-1], states[1:], strict=True):
        expected = robot.f(x) + robot.g(x) @ (u + paper.h(x))
        expected += robot.g(x) @ (1.5 * np.sin(12.0 * x[0]) * np.array([1.0, -1.0]))
        np.testing.assert_allclose(x_next, expected, atol=1e-14)


def test_the_disturbance_jumps_at_its_sample():
    config = SkidSteerConfig(disturbance_jump=[1.5, -0.5], disturbance_jump_sample=2)
    robot = config.make_model()
    plant = config.make_plant(robot)
    assert isinstance(plant, DisturbanceJumpPlant)
    assert [plant.get_output_port(i).get_name() for i in range(2)] == [
        "state",
        "disturbance",
    ]
    assert plant.get_input_port(0).get_name() == "control"
    u = np.array([1.0, 2.0])
    states, context = _states(plant, u, 4)
    smooth, _ = _states(ControlAffinePlant(robot), u, 2)
    np.testing.assert_array_equal(states[:3], smooth)  # x_0..x_2: before k_j
    jump = np.array([1.5, -0.5])
    for k in (2, 3):
        x = states[k]
        expected = robot.f(x) + robot.g(x) @ (u + jump + robot.h(x))
        np.testing.assert_allclose(states[k + 1], expected, atol=1e-14)
    # The disturbance output at t = 3.5 Ts is h(x_4) + Δ.
    np.testing.assert_allclose(
        plant.GetOutputPort("disturbance").Eval(context),
        robot.h(states[4]) + jump,
        atol=1e-14,
    )


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"disturbance_sine_amplitude": -1.0}, "disturbance_sine_amplitude"),
        ({"disturbance_sine_frequency": float("nan")}, "disturbance_sine_frequency"),
        ({"disturbance_jump": [1.0]}, "disturbance_jump"),
        ({"disturbance_jump": [1.0, float("inf")]}, "disturbance_jump"),
        ({"disturbance_jump_sample": -1}, "disturbance_jump_sample"),
    ],
)
def test_bad_disturbance_options_name_the_field(changes, field):
    with pytest.raises(ValueError, match=f"model.{field}=.* allowed"):
        SkidSteerConfig(**changes).validate()
