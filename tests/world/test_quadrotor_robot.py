"""QuadrotorRobot: Drake's QuadrotorPlant with a heavier mass, its ports,
and the hover thrust of the model's mass sinking the heavier plant."""

import numpy as np
import pytest
from pydrake.examples import QuadrotorPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_deepmpc.world.quadrotor_robot import QuadrotorRobot, heavier_quadrotor
from tests.fixtures import feedthroughs

T = 0.5


def test_only_the_mass_is_scaled():
    nominal, heavier = QuadrotorPlant(), heavier_quadrotor(1.5)
    assert heavier.m() == pytest.approx(1.5 * nominal.m(), rel=1e-15)
    assert heavier.length() == nominal.length()
    np.testing.assert_array_equal(heavier.inertia(), nominal.inertia())
    assert heavier.force_constant() == nominal.force_constant()
    assert heavier.moment_constant() == nominal.moment_constant()


def test_ports_a_zero_disturbance_and_no_feedthrough():
    robot = QuadrotorRobot(1.2)
    assert robot.GetInputPort("control").size() == 4
    assert robot.GetOutputPort("state").size() == 12
    context = robot.CreateDefaultContext()
    assert context.num_continuous_states() == 12
    robot.GetInputPort("control").FixValue(context, np.full(4, 3.0))
    np.testing.assert_array_equal(
        robot.GetOutputPort("disturbance").Eval(context), np.zeros(4)
    )
    assert feedthroughs(robot) == set()


def _height_after(mass_scale):
    """z after T s from rest under each rotor's share of the thrust that
    holds Drake's nominal quadrotor."""
    nominal = QuadrotorPlant()
    hover = np.full(4, nominal.m() * nominal.g() / 4)
    builder = DiagramBuilder()
    robot = builder.AddSystem(QuadrotorRobot(mass_scale))
    thrust = builder.AddSystem(ConstantVectorSource(hover))
    builder.Connect(thrust.get_output_port(), robot.GetInputPort("control"))
    simulator = Simulator(builder.Build())
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    simulator.AdvanceTo(T)
    state = robot.GetOutputPort("state").Eval(
        robot.GetMyContextFromRoot(simulator.get_context())
    )
    return state[2], nominal.g()


def test_the_models_hover_thrust_holds_the_nominal_mass_and_sinks_a_heavier_one():
    z, _ = _height_after(1.0)
    assert abs(z) < 1e-9
    z, g = _height_after(1.2)
    # F = m g with the true mass 1.2 m: z'' = g / 1.2 − g = −g / 6.
    assert z == pytest.approx(-0.5 * (g / 6) * T**2, rel=1e-6)
