"""MultibodyRobot: the continuous plant of a URDF/SDF (a file, a URL or its
text) or of a finalized plant, driven by u + τ_d, its ``disturbance`` in the
model's units, and link masses the file has wrong."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_deepmpc.experiments.robots import ActuatorEffectsConfig, DrakeRobotConfig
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


def _text(url):
    return Path(PackageMap().ResolveUrl(url)).read_text()


def _xdot(robot, x, u):
    context = robot.CreateDefaultContext()
    robot.set_state(context, x)
    robot.GetInputPort("control").FixValue(context, u)
    return robot.EvalTimeDerivatives(context).CopyToVector()


X = np.array([0.1, 3.0, 0.4, -0.2])


@pytest.mark.parametrize("url", [CART_POLE, PENDULUM])
def test_model_text_parses_as_its_file_and_its_format_is_detected(url):
    x = X[:4] if url == CART_POLE else X[1::2]
    from_file = MultibodyRobot(url, EFFECTS, [2.0], np.zeros(len(x)))
    from_text = MultibodyRobot("\n  " + _text(url), EFFECTS, [2.0], np.zeros(len(x)))
    np.testing.assert_array_equal(
        _xdot(from_text, x, [1.5]), _xdot(from_file, x, [1.5])
    )
    assert from_text.plant().GetStateNames() == from_file.plant().GetStateNames()


def test_model_text_takes_link_mass_scale_and_an_explicit_file_type():
    heavy = parse_robot(_text(PENDULUM), MultibodyPlant(0.0), {"arm_com": 1.2})
    assert heavy.GetBodyByName("arm_com").default_mass() == pytest.approx(0.6)
    sdf = parse_robot(_text(CART_POLE), MultibodyPlant(0.0), file_type="sdf")
    assert sdf.HasBodyNamed("Pole")
    with pytest.raises(ValueError, match="the model text has no link 'tip'"):
        parse_robot(_text(PENDULUM), MultibodyPlant(0.0), {"tip": 1.2})


def test_bad_model_text_and_file_type_name_what_is_allowed():
    with pytest.raises(ValueError, match=r"root element <mujoco>.*<robot>"):
        parse_robot("<mujoco model='m'/>", MultibodyPlant(0.0))
    with pytest.raises(ValueError, match="model text is not XML"):
        parse_robot("<robot name='r'>", MultibodyPlant(0.0))
    with pytest.raises(ValueError, match=r"file_type='yaml'.*\['sdf', 'urdf'\]"):
        parse_robot(_text(PENDULUM), MultibodyPlant(0.0), file_type="yaml")
    with pytest.raises(ValueError, match="file_type='urdf' is for model text only"):
        parse_robot(PENDULUM, MultibodyPlant(0.0), file_type="urdf")


def _plant_and_scene_graph(url):
    plant, scene_graph = AddMultibodyPlantSceneGraph(DiagramBuilder(), 0.0)
    Parser(plant).AddModels(url=url)
    plant.Finalize()
    return plant, scene_graph


def test_a_finalized_plant_with_its_scene_graph_is_simulated_as_a_clone():
    # The pendulum has collision geometry: its plant needs the geometry
    # queries of its SceneGraph, which the robot's clone must answer.
    plant, scene_graph = _plant_and_scene_graph(PENDULUM)
    x0 = np.array([0.7, 0.0])
    robot = MultibodyRobot(plant, EFFECTS, [2.0], x0, scene_graph=scene_graph)
    assert robot.plant() is not plant
    assert robot.plant().GetDefaultPositions() == pytest.approx([0.7])
    x = np.array([0.3, -0.4])
    from_file = MultibodyRobot(PENDULUM, EFFECTS, [2.0], np.zeros(2))
    np.testing.assert_array_equal(_xdot(robot, x, [0.5]), _xdot(from_file, x, [0.5]))
    context = robot.CreateDefaultContext()
    query = robot.GetOutputPort("query_object").Eval(context)
    assert query.inspector().num_geometries() == (
        scene_graph.model_inspector().num_geometries()
    )
    # The user's plant is left as it was, free for a model or a diagram.
    assert plant.GetDefaultPositions() == pytest.approx([0.0])


def test_a_models_plant_without_geometry_is_a_robot_too():
    plant = parse_robot(CART_POLE, MultibodyPlant(0.0))
    robot = MultibodyRobot(plant, EFFECTS, [2.0], np.zeros(4))
    from_file = MultibodyRobot(CART_POLE, EFFECTS, [2.0], np.zeros(4))
    np.testing.assert_array_equal(_xdot(robot, X, [1.5]), _xdot(from_file, X, [1.5]))
    context = robot.CreateDefaultContext()
    query = robot.GetOutputPort("query_object").Eval(context)
    assert query.inspector().num_geometries() == 0


def test_a_plant_source_refuses_what_it_cannot_honour():
    plant, scene_graph = _plant_and_scene_graph(PENDULUM)
    bare = parse_robot(PENDULUM, MultibodyPlant(0.0))
    x0 = np.zeros(2)
    with pytest.raises(ValueError, match="scene_graph: .*allowed: that SceneGraph"):
        MultibodyRobot(plant, EFFECTS, [1.0], x0)
    _, other = _plant_and_scene_graph(PENDULUM)
    with pytest.raises(ValueError, match="scene_graph: .*allowed: that SceneGraph"):
        MultibodyRobot(plant, EFFECTS, [1.0], x0, scene_graph=other)
    crowded, shared = _plant_and_scene_graph(PENDULUM)
    cart_pole = MultibodyPlant(0.0)
    cart_pole.RegisterAsSourceForSceneGraph(shared)
    Parser(cart_pole, "cart_pole").AddModels(url=CART_POLE)
    cart_pole.Finalize()
    with pytest.raises(ValueError, match="scene_graph also holds the moving frames"):
        MultibodyRobot(crowded, EFFECTS, [1.0], x0, scene_graph=shared)
    with pytest.raises(ValueError, match="scene_graph: .*no geometry.*allowed: None"):
        MultibodyRobot(bare, EFFECTS, [1.0], x0, scene_graph=scene_graph)
    with pytest.raises(ValueError, match="scene_graph is for a MultibodyPlant"):
        MultibodyRobot(PENDULUM, EFFECTS, [1.0], x0, scene_graph=scene_graph)
    with pytest.raises(ValueError, match=r"link_mass_scale=\{'arm': 1.5\}"):
        MultibodyRobot(bare, EFFECTS, [1.0], x0, {"arm": 1.5})
    with pytest.raises(ValueError, match="file_type='urdf' is for model text only"):
        MultibodyRobot(bare, EFFECTS, [1.0], x0, file_type="urdf")
    unfinalized = MultibodyPlant(0.0)
    Parser(unfinalized).AddModels(url=PENDULUM)
    with pytest.raises(ValueError, match="source: call MultibodyPlant.Finalize"):
        MultibodyRobot(unfinalized, EFFECTS, [1.0], x0)
    discrete = parse_robot(PENDULUM, MultibodyPlant(0.01))
    with pytest.raises(ValueError, match=r"source.time_step\(\)=0.01 .*allowed: 0"):
        MultibodyRobot(discrete, EFFECTS, [1.0], x0)


def test_a_config_holding_the_model_text_builds_the_model_and_the_robot():
    config = DrakeRobotConfig(
        file=_text(CART_POLE),
        initial_state=[0.0, 3.0, 0.0, 0.0],
        state_setpoint=[0.0, np.pi, 0.0, 0.0],
        state_lower=[-1.5, 2.3, -2.0, -4.0],
        state_upper=[1.5, 4.0, 2.0, 4.0],
        effort_limits=[30.0],
        actuator_effects=EFFECTS,
        link_mass_scale={"Pole": 1.5},
    )
    config.validate()
    model = config.make_model()
    assert model.plant.HasBodyNamed("Pole")
    robot = config.make_plant(model)
    heavy = MultibodyRobot(CART_POLE, EFFECTS, [1.0], np.zeros(4), {"Pole": 1.5})
    np.testing.assert_array_equal(_xdot(robot, X, [1.0]), _xdot(heavy, X, [1.0]))
    with pytest.raises(ValueError, match="model.file"):
        DrakeRobotConfig(file="  ").validate()
