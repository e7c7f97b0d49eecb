"""Pictures of the system: diagram renderings, a Meshcat animation of the
skid-steer robot driving between two crop rows, and of a Drake robot drawn
from its own URDF/SDF geometry."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Box,
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from drake_deepmpc.world.multibody_robot import parse_robot

#: Lateral position of the crop rows [m]: just outside the lane y ∈ [−0.5, 0.5].
CROP_ROW_Y = 0.6
ROBOT_SIZE = (0.5, 0.35, 0.2)  # length, width, height [m]
RUN_COLORS = {
    "tube": Rgba(0.12, 0.47, 0.71, 1),
    "deep": Rgba(0.84, 0.15, 0.16, 1),
    "observer": Rgba(0.74, 0.74, 0.13, 1),
}


def render_diagram(diagram, path, max_depth=1):
    """Renders ``diagram.GetGraphvizString()`` with Graphviz's ``dot`` into
    ``path`` (the format from its suffix, e.g. .svg or .png).

    Returns:
        The path written, or None (with a message on stdout) when ``dot`` is
        not installed.
    """
    dot = shutil.which("dot")
    if dot is None:
        print("Graphviz 'dot' is not installed; skipped the diagram picture")
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [dot, f"-T{path.suffix.lstrip('.')}", "-o", str(path)],
        input=diagram.GetGraphvizString(max_depth=max_depth).encode(),
        check=True,
    )
    return path


def start_meshcat():
    """A Meshcat server bound to localhost."""
    params = MeshcatParams()
    params.host = "localhost"
    return Meshcat(params)


def _pose(state):
    x, y, theta = state[:3]
    return RigidTransform(
        RotationMatrix.MakeZRotation(theta), [x, y, ROBOT_SIZE[2] / 2]
    )


def draw_lane(meshcat, model, reference_states):
    """The two crop rows along the lane and the reference path x^r."""
    x_lo, x_hi = model.state_lower[0], model.state_upper[0]
    length = x_hi - x_lo + 1.0
    for side in (-1, 1):
        path = f"lane/crop_row_{'left' if side > 0 else 'right'}"
        meshcat.SetObject(path, Box(length, 0.1, 0.25), Rgba(0.2, 0.6, 0.2, 1))
        meshcat.SetTransform(
            path, RigidTransform([(x_lo + x_hi) / 2, side * CROP_ROW_Y, 0.125])
        )
    meshcat.SetObject(
        "lane/ground", Box(length, 2 * CROP_ROW_Y, 0.01), Rgba(0.55, 0.42, 0.3, 1)
    )
    meshcat.SetTransform("lane/ground", RigidTransform([(x_lo + x_hi) / 2, 0, -0.005]))
    points = np.vstack(
        [
            reference_states[:, 0],
            reference_states[:, 1],
            np.full(len(reference_states), 0.02),
        ]
    )
    meshcat.SetLine("lane/reference", points, 3.0, Rgba(0, 0, 0, 1))
    center = (x_lo + x_hi) / 2
    meshcat.SetCameraPose([center - 1.0, -2.2, 2.4], [center, 0.0, 0.0])


def animate_runs(meshcat, model, results):
    """Records every run's robot (body and heading) driving its logged states
    and publishes the recording (play it in the Meshcat page)."""
    first = next(iter(results.values()))
    draw_lane(meshcat, model, first.reference_states)
    fps = 1.0 / model.time_step
    meshcat.StartRecording(
        frames_per_second=fps, set_visualizations_while_recording=False
    )
    for name, result in results.items():
        body = f"robots/{name}/body"
        color = RUN_COLORS.get(name, Rgba(0.5, 0.5, 0.5, 1))
        meshcat.SetObject(body, Box(*ROBOT_SIZE), color)
        meshcat.SetObject(
            f"robots/{name}/body/heading", Box(0.25, 0.05, 0.05), Rgba(1, 1, 1, 1)
        )
        meshcat.SetTransform(
            f"robots/{name}/body/heading", RigidTransform([0.15, 0, ROBOT_SIZE[2] / 2])
        )
        trail = result.log.states[:, :2].T
        meshcat.SetLine(
            f"robots/{name}/trail",
            np.vstack([trail, np.full(trail.shape[1], 0.03)]),
            2.0,
            color,
        )
        for k, state in enumerate(result.log.states):
            meshcat.SetTransform(body, _pose(state), k * model.time_step)
    meshcat.StopRecording()
    meshcat.PublishRecording()


#: The spacing [m] of the runs' robots side by side in one animation.
ROBOT_SPACING = 1.5


def animate_robot_runs(meshcat, file, model, results):
    """Records every run's robot, drawn by Drake's `MeshcatVisualizer` from
    the geometry of ``file`` (its URDF/SDF), replaying the logged states; the
    runs stand side by side along y, in the order of ``results``."""
    meshcat.StartRecording(
        frames_per_second=1.0 / model.time_step,
        set_visualizations_while_recording=False,
    )
    for index, (name, result) in enumerate(results.items()):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        parse_robot(file, plant)
        prefix = f"robots/{name}"
        MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat, MeshcatVisualizerParams(prefix=prefix)
        )
        diagram = builder.Build()
        meshcat.SetTransform(prefix, RigidTransform([0.0, index * ROBOT_SPACING, 0.0]))
        context = diagram.CreateDefaultContext()
        plant_context = plant.GetMyMutableContextFromRoot(context)
        for k, state in enumerate(result.log.states):
            context.SetTime(k * model.time_step)
            plant.SetPositionsAndVelocities(plant_context, state)
            diagram.ForcedPublish(context)
    meshcat.StopRecording()
    meshcat.PublishRecording()


def save_meshcat_html(model, results, path, meshcat=None, robot_file=None):
    """Writes the animation of :func:`animate_runs` (or, given the robot's
    ``robot_file``, of :func:`animate_robot_runs`) as a standalone HTML
    file."""
    meshcat = meshcat or start_meshcat()
    if robot_file is None:
        animate_runs(meshcat, model, results)
    else:
        animate_robot_runs(meshcat, robot_file, model, results)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())
    return path
