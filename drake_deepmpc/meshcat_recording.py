"""The package's Meshcat recording in a diagram of your own: your
`MultibodyPlant` drawn by Drake's `MeshcatVisualizer`, the controller's
reference preview x^r_{t..t+N} and predicted x_{t..t+N|t} as paths of a frame
of the robot, and the controller's label beside the robot, saved as one
standalone HTML file (:func:`add_meshcat_recording`)."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    QueryObject,
    Rgba,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_deepmpc.systems.context_scratch import declare_context_scratch
from drake_deepmpc.visualization import (
    add_labels,
    box_union,
    frame_camera,
    geometry_box,
    illustration_corners,
    run_color,
    start_meshcat,
)

#: At most this many markers per path (the horizon's knots, evenly picked).
PATH_MARKERS = 20
#: A marker's radius, a fraction of the diagonal of the robot's box at x_0.
_MARKER_RADIUS = 0.025
_REFERENCE_COLOR = Rgba(0.1, 0.1, 0.1, 1)
#: The predicted path's colour: orange, apart from every run's colour (the
#: robot's own).
PREDICTED_COLOR = Rgba(1.0, 0.55, 0.0, 1)


class PreviewPaths(LeafSystem):
    """Records, at each sample, where a frame of the robot would be along the
    controller's reference preview and its predicted trajectory, and the box
    the robot's geometry sweeps (for the label and the camera).

    .. pydrake_system::

        name: PreviewPaths
        input_ports:
        - state_reference
        - predicted_states
        - query_object

    ``state_reference`` and ``predicted_states`` are the controller's outputs
    ((N+1)·n: x^r_{t..t+N} and x_{t..t+N|t}); each knot x = [q; v] of
    ``plant`` places ``frame``, drawn as a marker under ``<prefix>/reference``
    (dark grey) and ``<prefix>/predicted`` (orange), set at each
    sample's time into the Meshcat recording. ``query_object`` is the
    `SceneGraph`'s: the illustration geometry's box over the run is kept per
    Context (:meth:`swept_box`).

    Args:
        meshcat: The `Meshcat` to draw in.
        plant: The finalized `MultibodyPlant` whose state x = [q; v] the
            controller's model has.
        scene_graph: The plant's `SceneGraph`.
        horizon: N, the controller's preview horizon.
        time_step: Ts [s].
        frame: The frame of the point the paths follow.
        point: That point in ``frame`` (3 numbers).
        prefix: Meshcat path of the markers.
    """

    def __init__(
        self,
        meshcat,
        plant,
        scene_graph,
        horizon,
        time_step,
        frame,
        point,
        prefix,
    ):
        super().__init__()
        self._meshcat, self._plant, self._prefix = meshcat, plant, prefix
        self._frame, self._point = frame, np.asarray(point)
        self._n = n = plant.num_multibody_states()
        self._knots = np.unique(
            np.round(np.linspace(0, horizon, min(horizon + 1, PATH_MARKERS)))
        ).astype(int)
        self._corners = illustration_corners(scene_graph)
        self._reference = self.DeclareVectorInputPort(
            "state_reference", (horizon + 1) * n
        )
        self._predicted = self.DeclareVectorInputPort(
            "predicted_states", (horizon + 1) * n
        )
        self._query = self.DeclareAbstractInputPort(
            "query_object", AbstractValue.Make(QueryObject())
        )
        self._plant_context = declare_context_scratch(
            self, plant.CreateDefaultContext, "a plant context for the paths' knots"
        )
        self._swept = declare_context_scratch(
            self, _SweptBox, "the box the geometry swept, for the label"
        )
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(time_step, 0.0, self._publish)

    def swept_box(self, context):
        """(lower, upper) corners of the box the robot's illustration geometry
        swept so far in ``context`` (the root's or this system's).

        Args:
            context: The root context or this system's.
        """
        swept = self._swept(self.GetMyContextFromRoot(context))
        return swept.lower.copy(), swept.upper.copy()

    def _initialize(self, context):
        lower, upper = self._geometry_box(context)
        self._swept(context).reset(lower, upper)
        radius = _MARKER_RADIUS * max(np.linalg.norm(upper - lower), 1e-3)
        for kind, color in (
            ("reference", _REFERENCE_COLOR),
            ("predicted", PREDICTED_COLOR),
        ):
            for i in range(self._knots.size):
                self._meshcat.SetObject(
                    f"{self._prefix}/{kind}/{i}", Sphere(radius), color
                )
        return self._publish(context)

    def _publish(self, context):
        time = context.get_time()
        plant_context = self._plant_context(context)
        for kind, port in (
            ("reference", self._reference),
            ("predicted", self._predicted),
        ):
            knots = port.Eval(context).reshape(-1, self._n)[self._knots]
            for i, x in enumerate(knots):
                self._plant.SetPositionsAndVelocities(plant_context, x)
                pose = RigidTransform(
                    self._frame.CalcPoseInWorld(plant_context).multiply(self._point)
                )
                self._meshcat.SetTransform(f"{self._prefix}/{kind}/{i}", pose, time)
        self._swept(context).include(*self._geometry_box(context))
        return EventStatus.Succeeded()

    def _geometry_box(self, context):
        """The box around the illustration geometry now (the frame's origin
        alone for a robot without any)."""
        if self._corners:
            return geometry_box(self._query.Eval(context), self._corners)
        plant_context = self._plant_context(context)
        origin = self._frame.CalcPoseInWorld(plant_context).multiply(self._point)
        return origin, origin.copy()


class _SweptBox:
    def __init__(self):
        self.lower = np.full(3, np.inf)
        self.upper = np.full(3, -np.inf)

    def reset(self, lower, upper):
        self.lower, self.upper = lower.copy(), upper.copy()

    def include(self, lower, upper):
        self.lower = np.minimum(self.lower, lower)
        self.upper = np.maximum(self.upper, upper)


@dataclass
class MeshcatRecording:
    """What :func:`add_meshcat_recording` added: the `Meshcat`, its
    `MeshcatVisualizer`, the :class:`PreviewPaths` and the label's name."""

    meshcat: object
    visualizer: MeshcatVisualizer
    paths: PreviewPaths
    name: str

    def save_html(self, path, context):
        """Ends the recording, puts the label beside the box the robot swept
        in ``context`` (the root context after the run, e.g.
        ``simulator.get_context()``), points the camera at both and writes
        the scene and its recording as one standalone HTML file.

        Args:
            path: The HTML file (its folder is made if missing).
            context: The root context after the run.

        Returns:
            The path written.
        """
        self.meshcat.StopRecording()
        box = self.paths.swept_box(context)
        (label,) = add_labels(self.meshcat, [self.name], [box], axis=2)
        frame_camera(self.meshcat, *box_union([box, label]))
        self.meshcat.PublishRecording()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.meshcat.StaticHtml())
        return path


def add_meshcat_recording(
    builder, controller, plant, scene_graph, meshcat=None, name=None, frame=None
) -> MeshcatRecording:
    """Adds the package's recording to your own diagram, before
    ``builder.Build()``: a `MeshcatVisualizer` of ``scene_graph`` and a
    :class:`PreviewPaths` of ``controller``'s reference preview and
    predicted trajectory, and starts the Meshcat recording at the model's
    rate. Run your `Simulator`, then call :meth:`MeshcatRecording.save_html`.

    Args:
        builder: Your `DiagramBuilder`, holding ``controller``, ``plant`` and
            ``scene_graph`` (e.g. from ``AddMultibodyPlantSceneGraph``).
        controller: A controller from ``drake_deepmpc.controllers`` whose
            model's state is the plant's [q; v] (a ``MultibodyPlantModel``).
        plant: The finalized `MultibodyPlant`.
        scene_graph: Its `SceneGraph`.
        meshcat: The `Meshcat` to draw in (None: a new one on localhost).
        name: The label's key: a run name of the figures (``deep``,
            ``tube``, …: their label and colour) or any text (grey); None: the
            controller's name (its class's, e.g. ``TubeMpcController``, when
            you gave it none).
        frame: The frame of ``plant`` whose origin the paths follow, e.g. one
            at an arm's tip added with ``plant.AddFrame(FixedOffsetFrame(...))``
            before ``Finalize()`` (None: the centre of mass of the plant's
            last body, the outer link of a serial arm).

    Raises:
        ValueError: when the controller's state is not the plant's [q; v].
    """
    n, model = plant.num_multibody_states(), controller.mpc().model
    if model.num_states != n:
        raise ValueError(
            f"controller {controller.get_name()!r} has a state of "
            f"{model.num_states} numbers, not the {n} of [q; v] of the plant "
            f"{plant.get_name()!r}; allowed: a controller of a MultibodyPlantModel "
            "of this plant"
        )
    meshcat = meshcat or start_meshcat()
    name = name or controller.get_name()
    if "@" in name or not name:  # Drake's name for an unnamed system
        name = type(controller).__name__
    time_step = model.time_step
    point = np.zeros(3)
    if frame is None:
        body = plant.get_body(BodyIndex(plant.num_bodies() - 1))
        frame = body.body_frame()
        point = body.CalcCenterOfMassInBodyFrame(plant.CreateDefaultContext())
    params = MeshcatVisualizerParams(
        prefix=f"robots/{name}", default_color=run_color(name), publish_period=time_step
    )
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
    paths = builder.AddNamedSystem(
        f"preview_paths_{name}",
        PreviewPaths(
            meshcat,
            plant,
            scene_graph,
            controller.mpc().horizon,
            time_step,
            frame,
            point,
            f"paths/{name}",
        ),
    )
    for port in ("state_reference", "predicted_states"):
        builder.Connect(controller.GetOutputPort(port), paths.GetInputPort(port))
    builder.Connect(
        scene_graph.get_query_output_port(), paths.GetInputPort("query_object")
    )
    meshcat.StartRecording(frames_per_second=1.0 / time_step)
    return MeshcatRecording(meshcat, visualizer, paths, name)
