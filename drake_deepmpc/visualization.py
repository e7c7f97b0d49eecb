"""Pictures of the system: a Meshcat animation of the skid-steer robot
driving between two crop rows, and of a Drake robot drawn from its own
URDF/SDF geometry (or Drake's quadrotor), one per run, side by side and
labelled. The diagram pictures are in :mod:`drake_deepmpc.diagram_pictures`
(``diagram_svg`` and ``render_diagram`` import from here too)."""

from __future__ import annotations

import base64
import io
import itertools
import json
import struct
import tempfile
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from pydrake.examples import QuadrotorPlant
from pydrake.geometry import (
    Box,
    CalcObb,
    Cylinder,
    Mesh,
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

# The diagram pictures' documented import path.
from drake_deepmpc.diagram_pictures import diagram_svg as diagram_svg
from drake_deepmpc.diagram_pictures import render_diagram as render_diagram
from drake_deepmpc.plotting import COLORS, LABELS
from drake_deepmpc.world.multibody_robot import parse_robot

#: Lateral position of the crop rows [m]: just outside the lane y ∈ [−0.5, 0.5].
CROP_ROW_Y = 0.6
ROBOT_SIZE = (0.5, 0.35, 0.2)  # length, width, height [m]
#: Each run's colour, its colour in the figures (plotting.COLORS).
RUN_COLORS = {
    name: Rgba(*to_rgba(COLORS[name]))
    for name in ("tube", "deep", "deep_l1", "deep_fourier", "observer", "hybrid")
}


def start_meshcat():
    """A Meshcat server bound to localhost."""
    params = MeshcatParams()
    params.host = "localhost"
    return Meshcat(params)


def draw_lane(meshcat, model, reference_states):
    """The two crop rows along the lane and the reference path x^r.

    Args:
        meshcat: A pydrake `Meshcat`.
        model: The skid-steer model (its X gives the lane's extent).
        reference_states: x^r_0..x^r_T (T+1, n).
    """
    x_lo, x_hi = model.state_lower[0], model.state_upper[0]
    length, center = x_hi - x_lo + 1.0, (x_lo + x_hi) / 2
    for side in (-1, 1):
        path = f"lane/crop_row_{'left' if side > 0 else 'right'}"
        meshcat.SetObject(path, Box(length, 0.1, 0.25), Rgba(0.2, 0.6, 0.2, 1))
        meshcat.SetTransform(path, RigidTransform([center, side * CROP_ROW_Y, 0.125]))
    meshcat.SetObject(
        "lane/ground", Box(length, 2 * CROP_ROW_Y, 0.01), Rgba(0.55, 0.42, 0.3, 1)
    )
    meshcat.SetTransform("lane/ground", RigidTransform([center, 0, -0.005]))
    reference = reference_states[:, :2].T
    points = np.vstack([reference, np.full(reference.shape[1], 0.02)])
    meshcat.SetLine("lane/reference", points, 3.0, Rgba(0, 0, 0, 1))
    meshcat.SetCameraPose([center - 1.0, -2.2, 2.4], [center, 0.0, 0.0])


def animate_runs(meshcat, model, results):
    """Records every run's robot (body and heading) driving its logged states
    and publishes the recording (play it in the Meshcat page).

    Args:
        meshcat: A pydrake `Meshcat`.
        model: The skid-steer model.
        results: name -> :class:`~drake_deepmpc.experiments.paper.RunResult`.
    """
    first = next(iter(results.values()))
    draw_lane(meshcat, model, first.reference_states)
    fps = 1.0 / model.time_step
    meshcat.StartRecording(
        frames_per_second=fps, set_visualizations_while_recording=False
    )
    for name, result in results.items():
        body = f"robots/{name}/body"
        color = run_color(name)
        meshcat.SetObject(body, Box(*ROBOT_SIZE), color)
        heading = f"{body}/heading"
        meshcat.SetObject(heading, Box(0.25, 0.05, 0.05), Rgba(1, 1, 1, 1))
        meshcat.SetTransform(heading, RigidTransform([0.15, 0, ROBOT_SIZE[2] / 2]))
        trail = result.log.states[:, :2].T
        points = np.vstack([trail, np.full(trail.shape[1], 0.03)])
        meshcat.SetLine(f"robots/{name}/trail", points, 2.0, color)
        for k, (x, y, theta) in enumerate(result.log.states[:, :3]):
            rotation = RotationMatrix.MakeZRotation(theta)
            pose = RigidTransform(rotation, [x, y, ROBOT_SIZE[2] / 2])
            meshcat.SetTransform(body, pose, k * model.time_step)
    meshcat.StopRecording()
    meshcat.PublishRecording()


#: The gap between two runs' robots side by side, a fraction of the widest
#: robot's swept width.
ROBOT_GAP = 0.25
#: Meshcat's default camera has a vertical field of view of 75°; the framing
#: assumes a window at least this much wider than high.
_CAMERA_FOV = np.radians(75.0)
_MIN_ASPECT = 4 / 3
#: A label's height, a fraction of the tallest robot's swept height.
LABEL_HEIGHT = 0.3
#: In a column, a label's widest: this fraction of its robot's swept box's
#: larger side (width or height).
LABEL_WIDTH = 0.8
#: A label's longest line, in characters (a longer name wraps).
LABEL_CHARACTERS = 16
#: Room [m] around each robot's swept box.
_PAD = 0.05


def run_color(name):
    """The colour of run ``name``'s robot: its colour in the figures.

    Args:
        name: The run's controller name.
    """
    return RUN_COLORS.get(name, Rgba(0.5, 0.5, 0.5, 1))


def animate_robot_runs(meshcat, file, model, results):
    """Records every run's robot, drawn by Drake's `MeshcatVisualizer` from
    the geometry of ``file`` (its URDF/SDF), replaying the logged states.

    The robots stand side by side across the camera's view, in the order of
    ``results`` (left to right in a row, top to bottom in a column), each in
    its run's colour (:func:`run_color`) where the file gives its geometry
    none and labelled with its name in the figures. Each is shifted by the
    space its geometry sweeps over the whole recording, so no robot ever
    covers another, and the camera looks along +y at all of them and their
    labels (:func:`frame_camera`).

    Args:
        meshcat: A pydrake `Meshcat`.
        file: The robot's URDF/SDF: a path, a ``package://`` URL or its text.
        model: The controllers' model.
        results: name -> :class:`~drake_deepmpc.experiments.paper.RunResult`.
    """
    _record_side_by_side(
        meshcat,
        model,
        results,
        lambda name, result: _replay(meshcat, file, model, name, result),
    )


def animate_quadrotor_runs(meshcat, model, results):
    """Records every run's quadrotor (a cross of two arms with a rotor at
    each tip, in its run's colour) flying its logged states, with the path
    it flew (its colour) and the reference x^r (black), side by side and
    labelled as :func:`animate_robot_runs` places robots. Drawn here
    rather than by Drake's `QuadrotorGeometry`, whose mesh is a download.

    Args:
        meshcat: A pydrake `Meshcat`.
        model: The quadrotor model.
        results: name -> :class:`~drake_deepmpc.experiments.paper.RunResult`.
    """
    _record_side_by_side(
        meshcat,
        model,
        results,
        lambda name, result: _replay_quadrotor(meshcat, model, name, result),
    )


def _record_side_by_side(meshcat, model, results, replay):
    """Records ``replay(name, result)`` of every run (which draws it under
    ``robots/<name>`` and returns the box it sweeps), then shifts the runs
    side by side, labels them, frames the camera and publishes."""
    meshcat.StartRecording(
        frames_per_second=1.0 / model.time_step,
        set_visualizations_while_recording=False,
    )
    swept = [replay(name, result) for name, result in results.items()]
    meshcat.StopRecording()
    # A row along x or a column along z (both across the view): whichever
    # lets the camera come closer, so the robots are drawn larger. A
    # cart-pole, wide where it slides, stacks; a tall arm stands in a row.
    axis, boxes = min(
        ((axis, side_by_side(swept, axis)) for axis in (0, 2)),
        key=lambda layout: _distance(*box_union(layout[1])),
    )
    for name, (lower, _), (own_lower, _) in zip(results, boxes, swept):
        meshcat.SetTransform(f"robots/{name}", RigidTransform(lower - own_lower))
    # The world's axes would mark where the first robot would stand alone.
    meshcat.SetProperty("/Axes", "visible", False)
    labels = add_labels(meshcat, list(results), boxes, axis)
    frame_camera(meshcat, *box_union(boxes + labels))
    meshcat.PublishRecording()


def side_by_side(swept, axis):
    """The boxes ``swept`` shifted one after another along ``axis``,
    :data:`ROBOT_GAP` of the largest apart: x, left to right from the first
    where it would stand alone; z, top to bottom down to the last where it
    would stand alone (so none is lower). How :func:`animate_robot_runs`
    places the runs' robots.

    Args:
        swept: (lower, upper) corner pairs, the boxes each robot sweeps.
        axis: 0 (a row along x) or 2 (a column along z).
    """
    gap = ROBOT_GAP * max(upper[axis] - lower[axis] for lower, upper in swept)
    ordered = swept if axis == 0 else swept[::-1]
    boxes, edge = [], ordered[0][0][axis]
    for lower, upper in ordered:
        shift = np.zeros(3)
        shift[axis] = edge - lower[axis]
        boxes.append((lower + shift, upper + shift))
        edge = upper[axis] + shift[axis] + gap
    return boxes if axis == 0 else boxes[::-1]


def box_union(boxes):
    """The (lower, upper) corners of the box around all of ``boxes``.

    Args:
        boxes: (lower, upper) corner pairs.
    """
    return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


def _replay(meshcat, file, model, name, result):
    """Records run ``name``'s robot replaying its logged states under
    ``robots/<name>``; returns the (lower, upper) corners of the box its
    drawn geometry sweeps, in its own world frame."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    parse_robot(file, plant)
    MeshcatVisualizer.AddToBuilder(
        builder,
        scene_graph,
        meshcat,
        MeshcatVisualizerParams(prefix=f"robots/{name}", default_color=run_color(name)),
    )
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    query = scene_graph.get_query_output_port()
    scene_context = scene_graph.GetMyContextFromRoot(context)
    corners = illustration_corners(scene_graph)
    boxes = []
    for k, state in enumerate(result.log.states):
        context.SetTime(k * model.time_step)
        plant.SetPositionsAndVelocities(plant_context, state)
        diagram.ForcedPublish(context)
        if corners:
            boxes.append(geometry_box(query.Eval(scene_context), corners))
    # Nothing drawn: the robot is its frame's origin.
    lower, upper = box_union(boxes) if boxes else (np.zeros(3), np.zeros(3))
    return lower - _PAD, upper + _PAD


#: The 8 corners of the cube [−1, 1]³ (times a box's half widths: its corners).
BOX_CORNERS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))


def illustration_corners(scene_graph):
    """Each illustration geometry of ``scene_graph`` with the corners of its
    bounding box in its own frame, (3, 8) (a half space has no box).

    Args:
        scene_graph: A `SceneGraph`.
    """
    inspector = scene_graph.model_inspector()
    corners = []
    for geometry in inspector.GetAllGeometryIds(Role.kIllustration):
        box = CalcObb(inspector.GetShape(geometry))
        if box is not None:
            points = box.pose().multiply((BOX_CORNERS * box.half_width()).T)
            corners.append((geometry, points))
    return corners


def geometry_box(query, corners):
    """The (lower, upper) corners of the box around ``corners`` (of
    :func:`illustration_corners`, not empty) where ``query`` poses them.

    Args:
        query: The `SceneGraph`'s `QueryObject`.
        corners: The geometries and their corners in their own frames.
    """
    points = np.hstack([query.GetPoseInWorld(g).multiply(c) for g, c in corners])
    return points.min(axis=1), points.max(axis=1)


#: The drawn quadrotor: Drake's arm length [m] and a rotor's radius.
_ARM, _ROTOR = 0.15, 0.06


def _replay_quadrotor(meshcat, model, name, result):
    """Records run ``name``'s quadrotor at its logged states (position,
    roll-pitch-yaw) under ``robots/<name>``; returns the box it sweeps."""
    color, body = run_color(name), f"robots/{name}/body"
    for k in range(2):
        arm = Box(2 * _ARM, 0.02, 0.02) if k == 0 else Box(0.02, 2 * _ARM, 0.02)
        meshcat.SetObject(f"{body}/arm_{k}", arm, color)
    for k, (x, y) in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1))):
        path = f"{body}/rotor_{k}"
        meshcat.SetObject(path, Cylinder(_ROTOR, 0.01), Rgba(0.2, 0.2, 0.2, 1))
        meshcat.SetTransform(path, RigidTransform([x * _ARM, y * _ARM, 0.02]))
    states = result.log.states
    for k, state in enumerate(states):
        pose = RigidTransform(RollPitchYaw(state[3:6]), state[:3])
        meshcat.SetTransform(body, pose, k * model.time_step)
    # Where it flew, in its colour, and the reference x^r it tracked, black.
    meshcat.SetLine(f"robots/{name}/trail", states[:, :3].T, 2.0, color)
    reference = np.asarray(result.reference_states)[:, :3]
    meshcat.SetLine(f"robots/{name}/reference", reference.T, 2.0, Rgba(0, 0, 0, 1))
    reach = _ARM + _ROTOR + _PAD
    points = np.vstack([states[:, :3], reference])
    return points.min(axis=0) - reach, points.max(axis=0) + reach


def _distance(lower, upper):
    """How far from the box [lower, upper]'s centre, along y, Meshcat's
    default camera sees all of it with a margin, in a window at least 4:3."""
    half = (upper - lower) / 2
    tan_half_fov = np.tan(_CAMERA_FOV / 2)
    return half[1] + 1.25 * max(
        half[0] / (tan_half_fov * _MIN_ASPECT), half[2] / tan_half_fov
    )


def frame_camera(meshcat, lower, upper):
    """Places Meshcat's default camera on the −y side of the box [lower,
    upper], looking along +y (x to the right, z up) at its centre from just
    far enough that the whole box is in view (:func:`_distance`).

    Args:
        meshcat: A pydrake `Meshcat`.
        lower: The box's lower corner (3,).
        upper: The box's upper corner (3,).
    """
    center = (lower + upper) / 2
    distance = _distance(lower, upper)
    # A little above the centre: the robots' tops and the floor both show.
    camera = center + np.array([0.0, -distance, 0.2 * distance])
    meshcat.SetCameraPose(camera, center)


def add_labels(meshcat, names, boxes, axis):
    """Draws each run's name in the figures (``plotting.LABELS``, wrapped at
    :data:`LABEL_CHARACTERS`), in its colour, on a plate facing the camera
    beside its robot's box: left of it in a column (``axis`` 2, no wider
    than :data:`LABEL_WIDTH` of the box's larger side), above it in a row
    (``axis`` 0), no wider there than its share of the row. All the
    names are drawn at one size, so none looks more important.

    Args:
        meshcat: A pydrake `Meshcat`.
        names: The runs' controller names.
        boxes: Each robot's (lower, upper) box, in the order of ``names``.
        axis: 2 for robots in a column, 0 for a row.

    Returns:
        The plates' (lower, upper) boxes.
    """
    pngs = [
        _text_png(
            textwrap.fill(LABELS.get(name, name), LABEL_CHARACTERS), run_color(name)
        )
        for name in names
    ]
    # Each PNG's (width, height) in pixels, from its IHDR chunk; the text's
    # size in pixels is the same in all of them.
    pixels = np.array([struct.unpack(">II", png[16:24]) for png in pngs], float)
    sizes = np.array([upper - lower for lower, upper in boxes])
    # Metres per pixel: a one-line name LABEL_HEIGHT of the tallest robot
    # high, but each plate within its robot's height...
    scale = min(
        LABEL_HEIGHT * sizes[:, 2].max() / pixels[:, 1].min(),
        np.min(sizes[:, 2] / pixels[:, 1]),
    )
    if axis == 0:
        # ... and in a row within its robot's width and the gap, so that
        # neighbours' labels never overlap.
        room = sizes[:, 0] + ROBOT_GAP * sizes[:, 0].max()
    else:
        # ... and in a column, beside its robot, a fraction of the robot's
        # larger side wide: the robots, not the names, fill the view.
        room = LABEL_WIDTH * np.max(sizes[:, [0, 2]], axis=1)
    scale = min(scale, np.min(room / pixels[:, 0]))
    plates = []
    # Meshcat reads a mesh's file when it is set: the folder can go after.
    with tempfile.TemporaryDirectory() as folder:
        for name, png, (width, height), (lower, upper) in zip(
            names, pngs, scale * pixels, boxes
        ):
            margin = 0.1 * height
            # At the front of the box (its lowest y): the robot hides no part.
            if axis == 0:
                x, z = (lower[0] + upper[0]) / 2, upper[2] + margin + height / 2
            else:
                x, z = lower[0] - margin - width / 2, (lower[2] + upper[2]) / 2
            center = np.array([x, lower[1], z])
            path = Path(folder) / f"{name}.gltf"
            path.write_text(_plate_gltf(png, width, height))
            meshcat.SetObject(f"labels/{name}", Mesh(str(path)), Rgba(1, 1, 1, 1))
            meshcat.SetTransform(f"labels/{name}", RigidTransform(center))
            half = np.array([width, 0.0, height]) / 2
            plates.append((center - half, center + half))
    return plates


def _text_png(text, color):
    """``text`` in ``color`` on a PNG cropped to it."""
    figure = Figure()
    # Bold on a pale backing: legible on Meshcat's grey in every run colour.
    figure.text(
        0,
        0,
        text,
        fontsize=48,
        fontweight="bold",
        color=(color.r(), color.g(), color.b()),
        bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"},
    )
    buffer = io.BytesIO()
    figure.savefig(
        buffer, format="png", transparent=True, bbox_inches="tight", pad_inches=0.02
    )
    return buffer.getvalue()


def _plate_gltf(png, width, height):
    """A glTF (its data inline) of a ``width`` × ``height`` plate showing the
    ``png``, unlit so the text keeps its colour. glTF is y-up; Drake turns it
    z-up, so the plate stands in the x-z plane facing −y, the camera."""
    w, h = width / 2, height / 2
    positions = np.array([[-w, -h, 0], [w, -h, 0], [w, h, 0], [-w, h, 0]], np.float32)
    uvs = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)
    indices = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    data = positions.tobytes() + uvs.tobytes() + indices.tobytes()

    def uri(kind, content):
        return f"data:{kind};base64,{base64.b64encode(content).decode()}"

    views = [(0, 48), (48, 32), (80, 12)]  # (offset, length) of the three arrays
    return json.dumps(
        {
            "asset": {"version": "2.0"},
            "extensionsUsed": ["KHR_materials_unlit"],
            "scene": 0,
            "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0}],
            "meshes": [
                {
                    "primitives": [
                        {
                            "attributes": {"POSITION": 0, "TEXCOORD_0": 1},
                            "indices": 2,
                            "material": 0,
                        }
                    ]
                }
            ],
            "materials": [
                {
                    "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}},
                    "alphaMode": "BLEND",
                    "doubleSided": True,
                    "extensions": {"KHR_materials_unlit": {}},
                }
            ],
            "textures": [{"source": 0}],
            "images": [{"uri": uri("image/png", png)}],
            "buffers": [
                {"byteLength": len(data), "uri": uri("application/octet-stream", data)}
            ],
            "bufferViews": [
                {"buffer": 0, "byteOffset": offset, "byteLength": length}
                for offset, length in views
            ],
            "accessors": [
                {
                    "bufferView": 0,
                    "componentType": 5126,  # float
                    "count": 4,
                    "type": "VEC3",
                    "min": [-w, -h, 0],
                    "max": [w, h, 0],
                },
                {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
                {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"},
            ],
        }
    )


def save_meshcat_html(model, results, path, meshcat=None, robot_file=None):
    """Writes the animation of :func:`animate_runs` (or, given the robot's
    ``robot_file``, of :func:`animate_robot_runs`; for a model of Drake's
    `QuadrotorPlant`, of :func:`animate_quadrotor_runs`) as a standalone
    HTML file.

    Args:
        model: The controllers' model.
        results: name -> :class:`~drake_deepmpc.experiments.paper.RunResult`.
        path: The HTML file (its folder is made if missing).
        meshcat: A pydrake `Meshcat`, or None to start one.
        robot_file: The robot's URDF/SDF, or None.

    Returns:
        The path written.
    """
    meshcat = meshcat or start_meshcat()
    if isinstance(getattr(model, "system", None), QuadrotorPlant):
        animate_quadrotor_runs(meshcat, model, results)
    elif robot_file is None:
        animate_runs(meshcat, model, results)
    else:
        animate_robot_runs(meshcat, robot_file, model, results)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())
    return path
