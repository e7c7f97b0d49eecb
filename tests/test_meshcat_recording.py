"""The package's Meshcat recording in a user's own MultibodyPlant + SceneGraph
diagram: the robot, the reference and predicted paths, its label, as HTML."""

import base64
import re

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_deepmpc.config import ControllerConfig, TrackingMpcConfig
from drake_deepmpc.controllers import build_tube_mpc_controller
from drake_deepmpc.meshcat_recording import PATH_MARKERS, add_meshcat_recording
from drake_deepmpc.models import MultibodyPlantModel
from drake_deepmpc.visualization import start_meshcat

PENDULUM = "package://drake/examples/pendulum/Pendulum.urdf"
STEPS = 8


def _own_diagram(meshcat, name=None, controller_name="arm"):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    Parser(plant).AddModels(url=PENDULUM)
    plant.Finalize()
    # The model's own plant: the diagram's, registered with the SceneGraph,
    # needs its query port to compute its dynamics.
    model_plant = MultibodyPlant(0.0)
    Parser(model_plant).AddModels(url=PENDULUM)
    model_plant.Finalize()
    model = MultibodyPlantModel(
        model_plant,
        time_step=0.05,
        initial_state=[2.54, 0.0],
        state_setpoint=[np.pi, 0.0],
        state_lower=[1.64, -6.0],
        state_upper=[4.64, 6.0],
        effort_limits=[5.0],
    )
    config = ControllerConfig(
        learning_authority=0.0,
        mpc=TrackingMpcConfig(
            solver="daqp",
            horizon=10,
            state_weights=[10.0, 0.5],
            input_weights=[0.1],
            terminal_weights=[1e5, 1e5],
        ),
    )
    config.governor.tightening_center = "setpoint"
    controller = builder.AddSystem(
        build_tube_mpc_controller(
            model, config, name=controller_name, continuous_plant=True
        )
    )
    builder.Connect(plant.get_state_output_port(), controller.get_input_port_state())
    builder.Connect(
        controller.get_output_port_control(), plant.get_actuation_input_port()
    )
    recording = add_meshcat_recording(
        builder, controller, plant, scene_graph, meshcat, name=name
    )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant.SetPositionsAndVelocities(
        plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()),
        model.initial_state,
    )
    return recording, simulator, model


def test_the_recording_of_an_own_diagram_is_saved_with_its_label(tmp_path):
    meshcat = start_meshcat()
    empty = len(meshcat.StaticHtml())
    recording, simulator, model = _own_diagram(meshcat)
    simulator.AdvanceTo(STEPS * model.time_step)
    path = recording.save_html(tmp_path / "own.html", simulator.get_context())
    html = path.read_text()
    assert html.startswith("<!DOCTYPE html>")
    assert len(html) > empty + 1000  # the scene and the recording are embedded
    # The file itself holds the label and the paths: Meshcat's commands,
    # msgpack in base64, set them.
    commands = [
        base64.b64decode(blob)
        for blob in re.findall(r"base64,([A-Za-z0-9+/=]+)", html)
    ]
    for meshcat_path in ("/drake/labels/arm", "/drake/paths/arm/predicted/0"):
        assert any(meshcat_path.encode() in command for command in commands)
    assert meshcat.HasPath("/drake/labels/arm")  # the controller's name
    assert meshcat.HasPath("/drake/robots/arm")  # the plant's geometry
    # One marker per knot of the horizon N = 10, on each path.
    last = min(10, PATH_MARKERS - 1)
    for kind in ("reference", "predicted"):
        assert meshcat.HasPath(f"/drake/paths/arm/{kind}/{last}")
        assert not meshcat.HasPath(f"/drake/paths/arm/{kind}/{last + 1}")
    # The label stands beside the box the pendulum swept, not over it.
    lower, upper = recording.paths.swept_box(simulator.get_context())
    assert np.all(lower < upper)


def test_a_run_name_gives_the_figures_label(tmp_path):
    meshcat = start_meshcat()
    recording, simulator, model = _own_diagram(meshcat, name="tube")
    simulator.AdvanceTo(3 * model.time_step)
    recording.save_html(tmp_path / "tube.html", simulator.get_context())
    assert meshcat.HasPath("/drake/labels/tube")


def test_an_unnamed_controller_is_labelled_by_its_class(tmp_path):
    meshcat = start_meshcat()
    recording, simulator, model = _own_diagram(meshcat, controller_name=None)
    simulator.AdvanceTo(model.time_step)
    recording.save_html(tmp_path / "unnamed.html", simulator.get_context())
    assert meshcat.HasPath("/drake/labels/TubeMpcController")


def test_a_controller_of_another_state_is_refused(robot):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    Parser(plant).AddModels(url=PENDULUM)
    plant.Finalize()
    controller = builder.AddSystem(
        build_tube_mpc_controller(robot, ControllerConfig(), name="skid")
    )
    with pytest.raises(ValueError, match=r"not the 2 of \[q; v\] of the plant"):
        add_meshcat_recording(builder, controller, plant, scene_graph, start_meshcat())
