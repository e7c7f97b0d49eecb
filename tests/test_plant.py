import numpy as np
from pydrake.systems.analysis import Simulator

from drake_deepmpc.systems.plant import ControlAffinePlant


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
