"""A robot from a URDF/SDF, simulated in continuous time with the actuator
effects its controller's model lacks."""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, Gain

from drake_deepmpc.world.actuator_effects import ActuatorEffects


def parse_robot(file, plant, link_mass_scale=None):
    """Adds the models of ``file`` (a ``package://`` URL or a path) to
    ``plant`` and finalizes it.

    Args:
        link_mass_scale: {link name: factor} multiplying those links' masses
            and rotational inertias (a payload, or a mass the file has
            wrong); the file is then parsed from its edited text, so any
            mesh it names must be a ``package://`` URL or an absolute path.
    """
    parser = Parser(plant)
    if link_mass_scale:
        path = PackageMap().ResolveUrl(file) if "://" in file else file
        text = _scaled_masses(Path(path).read_text(), link_mass_scale, file)
        parser.AddModelsFromString(text, Path(path).suffix.lstrip("."))
    elif "://" in file:
        parser.AddModels(url=file)
    else:
        parser.AddModels(file)
    plant.Finalize()
    return plant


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
    `MultibodyPlant` of ``file`` with its `SceneGraph`, driven by u + τ_d.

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
        file: The URDF/SDF (``package://drake/...`` or a path).
        effects: An ``ActuatorEffectsConfig`` (friction and bias per
            actuator).
        actuation_scale: The model's S (per actuator).
        initial_state: x_0 = [q_0; v_0] (the default positions are q_0's, the default
            velocities zero; :meth:`set_state` sets all of x_0 in a context).
        link_mass_scale: {link: factor}: the true masses differ from the
            file's (see :func:`parse_robot`).
    """

    def __init__(
        self, file, effects, actuation_scale, initial_state, link_mass_scale=None
    ):
        super().__init__()
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        parse_robot(file, plant, link_mass_scale)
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
        """The `MultibodyPlant`."""
        return self._plant

    def actuator_effects(self):
        """The :class:`ActuatorEffects`."""
        return self._effects

    def set_state(self, root_context, x):
        """Sets x = [q; v] in ``root_context``, the context of the diagram
        this robot is part of (or of the robot itself)."""
        self._plant.SetPositionsAndVelocities(
            self._plant.GetMyMutableContextFromRoot(root_context), x
        )
