"""MultibodyRobot: the continuous plant of a URDF/SDF driven by u + τ_d, its
``disturbance`` in the model's units, and link masses the file has wrong."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_deepmpc.world.actuator_effects import ActuatorEffectsConfig
from drake_deepmpc.world.multibody_robot import MultibodyRobot, parse_robot

CART_POLE = "package://drake/examples/multibody/cart_pole/cart_pole.sdf"
PENDULUM = "package://drake/examples/pendulum/Pendulum.urdf"
EFFECTS = ActuatorEffectsConfig(
    viscous_friction=[0.5], coulomb_friction=[0.3], smoothing_velocity=0.05, bias=[0.1]
)


def _derivatives(plant, x, actuation):
    """ẋ of a bare ``plant`` at x under ``actuation``."""
    context = plant.CreateDefaultContext()
    context.SetContinuousState(x)
    plant.get_actuation_input_port().FixValue(context, actuation)
    return plant.EvalTimeDerivatives(context).CopyToVector()


def test_ports():
    robot = MultibodyRobot(CART_POLE, EFFECTS, [2.0], np.zeros(4))
    assert robot.num_input_ports() == 1
    assert robot.get_input_port(0).get_name() == "control"
    names = [
        robot.get_output_port(i).get_name() for i in range(robot.num_output_ports())
    ]
    assert names == ["state", "disturbance", "query_object"]
    assert robot.GetInputPort("control").size() == 1
    assert robot.GetOutputPort("state").size() == 4
    assert robot.num_continuous_states() == 4
    assert robot.plant().num_actuators() == 1


def test_the_robot_adds_its_actuator_effects_where_the_actuator_acts():
    scale = 2.0
    robot = MultibodyRobot(CART_POLE, EFFECTS, [scale], np.zeros(4))
    context = robot.CreateDefaultContext()
    x = np.array([0.1, 3.0, 0.4, -0.2])
    robot.set_state(context, x)
    u = np.array([5.0])
    robot.GetInputPort("control").FixValue(context, u)
    v = x[2]  # the cart's velocity: its actuator drives the slider
    tau_d = -0.5 * v - 0.3 * np.tanh(v / 0.05) + 0.1
    np.testing.assert_allclose(robot.GetOutputPort("state").Eval(context), x)
    # h = S⁻¹ τ_d: in the model's units, not the actuator's.
    np.testing.assert_allclose(
        robot.GetOutputPort("disturbance").Eval(context), [tau_d / scale]
    )
    # The robot's ẋ is the bare plant's at u + τ_d, not at u.
    bare = parse_robot(CART_POLE, MultibodyPlant(0.0))
    xdot = robot.EvalTimeDerivatives(context).CopyToVector()
    np.testing.assert_allclose(xdot, _derivatives(bare, x, u + tau_d), atol=1e-12)
    assert not np.allclose(xdot, _derivatives(bare, x, u))


def test_no_effects_leave_the_plant_ideal():
    robot = MultibodyRobot(CART_POLE, ActuatorEffectsConfig(), [1.0], np.zeros(4))
    context = robot.CreateDefaultContext()
    x = np.array([0.0, 0.5, 1.0, 0.3])
    robot.set_state(context, x)
    robot.GetInputPort("control").FixValue(context, [2.0])
    np.testing.assert_array_equal(robot.GetOutputPort("disturbance").Eval(context), 0)
    bare = parse_robot(CART_POLE, MultibodyPlant(0.0))
    np.testing.assert_allclose(
        robot.EvalTimeDerivatives(context).CopyToVector(),
        _derivatives(bare, x, [2.0]),
        atol=1e-12,
    )


def test_initial_positions_are_the_defaults_and_set_state_works_from_a_root():
    x0 = np.array([0.2, 0.7, 0.0, 0.0])
    builder = DiagramBuilder()
    robot = builder.AddSystem(MultibodyRobot(CART_POLE, EFFECTS, [1.0], x0))
    source = builder.AddSystem(ConstantVectorSource([0.0]))
    builder.Connect(source.get_output_port(), robot.GetInputPort("control"))
    diagram = builder.Build()
    root = diagram.CreateDefaultContext()
    state = robot.GetOutputPort("state")
    np.testing.assert_allclose(state.Eval(robot.GetMyContextFromRoot(root)), x0)
    x = np.array([-0.1, 0.2, 0.3, -0.4])
    robot.set_state(root, x)
    np.testing.assert_allclose(state.Eval(robot.GetMyContextFromRoot(root)), x)


def test_link_mass_scale_weighs_the_simulated_links_only():
    exact = parse_robot(CART_POLE, MultibodyPlant(0.0))
    heavy = parse_robot(CART_POLE, MultibodyPlant(0.0), {"Pole": 1.5})
    M_exact = exact.CalcMassMatrix(exact.CreateDefaultContext())
    M_heavy = heavy.CalcMassMatrix(heavy.CreateDefaultContext())
    # The pole's 1 kg becomes 1.5 kg: it adds 0.5 kg to the cart's row and
    # scales the pole's own terms by 1.5.
    np.testing.assert_allclose(M_heavy[0, 0], M_exact[0, 0] + 0.5)
    np.testing.assert_allclose(M_heavy[1], 1.5 * M_exact[1])
    pendulum = parse_robot(PENDULUM, MultibodyPlant(0.0), {"arm_com": 1.2})
    assert pendulum.GetBodyByName("arm_com").default_mass() == pytest.approx(0.6)
    with pytest.raises(ValueError, match="no link 'tip'.*allowed: \\['arm'"):
        parse_robot(PENDULUM, MultibodyPlant(0.0), {"tip": 1.2})


def test_a_heavier_robot_moves_as_the_heavy_plant_and_reports_only_tau_d():
    robot = MultibodyRobot(CART_POLE, EFFECTS, [1.0], np.zeros(4), {"Pole": 1.5})
    context = robot.CreateDefaultContext()
    x = np.array([0.0, 0.4, 0.2, 0.1])
    robot.set_state(context, x)
    robot.GetInputPort("control").FixValue(context, [1.0])
    tau_d = -0.5 * 0.2 - 0.3 * np.tanh(0.2 / 0.05) + 0.1
    xdot = robot.EvalTimeDerivatives(context).CopyToVector()
    heavy = parse_robot(CART_POLE, MultibodyPlant(0.0), {"Pole": 1.5})
    exact = parse_robot(CART_POLE, MultibodyPlant(0.0))
    np.testing.assert_allclose(xdot, _derivatives(heavy, x, [1.0 + tau_d]), atol=1e-12)
    assert not np.allclose(xdot, _derivatives(exact, x, [1.0 + tau_d]))
    # The mass error is not a function of x alone: ``disturbance`` leaves it out.
    np.testing.assert_allclose(
        robot.GetOutputPort("disturbance").Eval(context), [tau_d]
    )
