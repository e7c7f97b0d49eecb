"""A robot from a URDF/SDF (a file, a URL or its text) or a finalized
`MultibodyPlant`, simulated in continuous time with the actuator
effects its controller's model lacks."""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, Gain

from drake_deepmpc.models.multibody import is_model_text, model_text_file_type
from drake_deepmpc.world.actuator_effects import ActuatorEffects


def parse_robot(source, plant, link_mass_scale=None, file_type=None):
    """Adds the models of ``source`` to ``plant`` and finalizes it.

    Args:
        source: A ``package://`` URL, a path, or the text of a URDF/SDF (a
            string that begins with '<', see :func:`is_model_text`). Any mesh
            that text names must be a ``package://`` URL or an absolute path:
            text has no folder to resolve a relative one against.
        plant: The `MultibodyPlant` to add them to, not yet finalized.
        link_mass_scale: {link name: factor} multiplying those links' masses
            and rotational inertias (a payload, or a mass the file has
            wrong); a file is then parsed from its edited text, so the same
            holds for its meshes.
        file_type: The text's format, "urdf" or "sdf"; None: from its root
            element (<robot> or <sdf>). Only for text (a file's is its
            suffix).

    Raises:
        ValueError: naming ``file_type`` when it is given for a path or URL
            or is not one Drake parses, and ``model.link_mass_scale`` for a
            link the model does not have with an inertial.
    """
    _add_models(Parser(plant), source, link_mass_scale, file_type)
    plant.Finalize()
    return plant


def _add_models(parser, source, link_mass_scale, file_type):
    """Adds the models of ``source`` to ``parser``'s plant: a file as it is,
    or from its text when masses are scaled (the edit is on the text)."""
    if is_model_text(source):
        text, name = source, "the model text"
        file_type = model_text_file_type(source, file_type)
    elif file_type is not None:
        raise ValueError(
            f"file_type={file_type!r} is for model text only; allowed for a "
            "path or URL: None (its suffix tells)"
        )
    elif link_mass_scale:
        path = PackageMap().ResolveUrl(source) if "://" in source else source
        text, name = Path(path).read_text(), source
        file_type = Path(path).suffix.lstrip(".")
    elif "://" in source:
        parser.AddModels(url=source)
        return
    else:
        parser.AddModels(source)
        return
    if link_mass_scale:
        text = _scaled_masses(text, link_mass_scale, name)
    parser.AddModelsFromString(text, file_type)


def _scaled_masses(text, link_mass_scale, file):
    """The URDF/SDF ``text`` with the named links' inertial scaled."""
    root = ElementTree.fromstring(text)
    links = {link.get("name"): link for link in root.iter("link")}
    for name, factor in link_mass_scale.items():
        if name not in links or links[name].find("inertial") is None:
            raise ValueError(
                f"model.link_mass_scale: {file} has no link {name!r} with an "
                f"inertial; allowed: {sorted(n for n in links if n)}"
            )
        inertial = links[name].find("inertial")
        for element in (inertial.find("mass"), inertial.find("inertia")):
            if element is None:
                continue
            # URDF keeps the numbers in attributes, SDF in element texts.
            for key, value in element.attrib.items():
                element.set(key, repr(factor * float(value)))
            for node in element.iter():
                if node.text and node.text.strip():
                    node.text = repr(factor * float(node.text))
    return ElementTree.tostring(root, encoding="unicode")


class MultibodyRobot(Diagram):
    """The true plant of a Drake-robot scenario: the continuous
    `MultibodyPlant` of ``source`` with its `SceneGraph`, driven by u + τ_d.

    .. pydrake_system::

        name: MultibodyRobot
        input_ports:
        - control
        output_ports:
        - state
        - disturbance
        - query_object

    ``control`` is the actuation [N or N·m], as the controllers output it;
    the :class:`ActuatorEffects` τ_d are added where the actuators act.
    ``state`` is x = [q; v]; ``disturbance`` is h = S⁻¹ τ_d, eq. (1)'s
    matched uncertainty in the model's input units (S: the model's
    ``actuation_scale``), without the effect of ``link_mass_scale`` (which
    is not a function of x alone); ``query_object`` is for a
    `MeshcatVisualizer`.

    Args:
        source: The URDF/SDF: a ``package://drake/...`` URL, a path or the
            model's text (see :func:`parse_robot`); or a finalized continuous
            `MultibodyPlant` (e.g. a ``MultibodyPlantModel``'s ``plant``),
            which the robot simulates a clone of, leaving it untouched.
        effects: An ``ActuatorEffectsConfig`` (friction and bias per
            actuator).
        actuation_scale: The model's S (per actuator).
        initial_state: x_0 = [q_0; v_0] (the default positions are q_0's, the default
            velocities zero; :meth:`set_state` sets all of x_0 in a context).
        link_mass_scale: {link: factor}: the true masses differ from the
            model's (see :func:`parse_robot`). Not for a plant: Drake fixes a
            finalized plant's default masses.
        file_type: The format of model text, as for :func:`parse_robot`.
        scene_graph: For a plant registered with a `SceneGraph` (its geometry),
            that SceneGraph; the robot clones it too, so no other source may
            have moving frames in it. None for a plant without geometry: the
            robot then has an empty SceneGraph (``query_object`` shows
            nothing).
    """

    def __init__(
        self,
        source,
        effects,
        actuation_scale,
        initial_state,
        link_mass_scale=None,
        *,
        file_type=None,
        scene_graph=None,
    ):
        super().__init__()
        builder = DiagramBuilder()
        if isinstance(source, MultibodyPlant):
            plant, scene_graph = _add_clone(
                builder, source, scene_graph, link_mass_scale, file_type
            )
        else:
            if scene_graph is not None:
                raise ValueError(
                    "scene_graph is for a MultibodyPlant source only; allowed "
                    "with a path, URL or model text: None"
                )
            plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
            parse_robot(source, plant, link_mass_scale, file_type)
        plant.SetDefaultPositions(np.asarray(initial_state)[: plant.num_positions()])
        m = plant.num_actuators()
        actuator = builder.AddNamedSystem(
            "actuator_effects",
            ActuatorEffects(
                plant,
                effects.viscous_friction or np.zeros(m),
                effects.coulomb_friction or np.zeros(m),
                effects.smoothing_velocity,
                effects.bias or np.zeros(m),
            ),
        )
        actuation = builder.AddNamedSystem("actuation", Adder(2, m))
        builder.ExportInput(actuation.get_input_port(0), "control")
        builder.Connect(actuator.get_output_port(), actuation.get_input_port(1))
        builder.Connect(actuation.get_output_port(), plant.get_actuation_input_port())
        builder.Connect(plant.get_state_output_port(), actuator.get_input_port())
        to_model_units = builder.AddNamedSystem(
            "to_model_units", Gain(1.0 / np.asarray(actuation_scale, dtype=float))
        )
        builder.Connect(actuator.get_output_port(), to_model_units.get_input_port())
        builder.ExportOutput(plant.get_state_output_port(), "state")
        builder.ExportOutput(to_model_units.get_output_port(), "disturbance")
        builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
        builder.BuildInto(self)
        self._plant = plant
        self._effects = actuator

    def plant(self):
        """The simulated `MultibodyPlant` (for a plant source, its clone)."""
        return self._plant

    def actuator_effects(self):
        """The :class:`ActuatorEffects`."""
        return self._effects

    def set_state(self, root_context, x):
        """Sets x = [q; v] in ``root_context``, the context of the diagram
        this robot is part of (or of the robot itself).

        Args:
            root_context: The root diagram's context.
            x: [q; v].
        """
        self._plant.SetPositionsAndVelocities(
            self._plant.GetMyMutableContextFromRoot(root_context), x
        )


def _add_clone(builder, plant, scene_graph, link_mass_scale, file_type):
    """Adds clones of the finalized ``plant`` and of its ``scene_graph`` (a
    fresh empty one if it has no geometry) to ``builder``, connected as
    `AddMultibodyPlantSceneGraph` connects them. A finalized plant belongs
    to one diagram; its clone (scalar conversion to the same scalar) can
    join another."""
    if not plant.is_finalized():
        raise ValueError("source: call MultibodyPlant.Finalize() first")
    if plant.time_step() != 0:
        raise ValueError(
            f"source.time_step()={plant.time_step()} is invalid; allowed: 0 (the "
            "robot is simulated in continuous time)"
        )
    if link_mass_scale:
        raise ValueError(
            f"link_mass_scale={dict(link_mass_scale)} is invalid for a "
            "MultibodyPlant source (Drake has no setter for a finalized plant's "
            "default masses); allowed: {} (give the URDF/SDF as a path, URL or "
            "text, or finalize the plant with the masses the robot should have)"
        )
    if file_type is not None:
        raise ValueError(
            f"file_type={file_type!r} is for model text only; allowed for a "
            "MultibodyPlant source: None"
        )
    if plant.geometry_source_is_registered():
        if scene_graph is None or not (
            scene_graph.model_inspector().SourceIsRegistered(plant.get_source_id())
        ):
            raise ValueError(
                "scene_graph: the plant's geometry is registered with a "
                "SceneGraph; allowed: that SceneGraph"
            )
        _check_only_source(scene_graph, plant.get_source_id())
        scene_graph = scene_graph.Clone()
    elif scene_graph is not None:
        raise ValueError(
            "scene_graph: the plant has no geometry registered with it; allowed: None"
        )
    else:
        scene_graph = SceneGraph()
    plant = builder.AddNamedSystem("plant", plant.Clone())
    builder.AddNamedSystem("scene_graph", scene_graph)
    if plant.geometry_source_is_registered():
        builder.Connect(
            plant.get_geometry_pose_output_port(),
            scene_graph.get_source_pose_port(plant.get_source_id()),
        )
        builder.Connect(
            scene_graph.get_query_output_port(),
            plant.get_geometry_query_input_port(),
        )
    return plant, scene_graph


def _check_only_source(scene_graph, source_id):
    """ValueError if another source has frames in ``scene_graph``: the
    clone would have their pose ports unconnected, which SceneGraph refuses
    when it is queried."""
    inspector = scene_graph.model_inspector()
    world = inspector.world_frame_id()
    others = [
        inspector.GetName(source)
        for source in inspector.GetAllSourceIds()
        if source != source_id
        and not inspector.BelongsToSource(world, source)
        and inspector.NumFramesForSource(source) > 0
    ]
    if others:
        raise ValueError(
            f"scene_graph also holds the moving frames of {others}; allowed: a "
            "SceneGraph with only this plant's frames (build the robot's plant "
            "in a diagram of its own)"
        )
