"""A robot from a URDF/SDF, simulated in continuous time with the actuator
effects its controller's model lacks."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, Gain

from drake_deepmpc.systems.actuator_effects import ActuatorEffects


def parse_robot(file, plant):
    """Adds the models of ``file`` (a ``package://`` URL or a path) to
    ``plant`` and finalizes it."""
    parser = Parser(plant)
    if "://" in file:
        parser.AddModels(url=file)
    else:
        parser.AddModels(file)
    plant.Finalize()
    return plant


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
    ``actuation_scale``); ``query_object`` is for a `MeshcatVisualizer`.

    Args:
        file: The URDF/SDF (``package://drake/...`` or a path).
        effects: An ``ActuatorEffectsConfig`` (friction and bias per
            actuator).
        actuation_scale: The model's S (per actuator).
        initial_state: x_0 = [q_0; v_0] (the default positions are q_0's, the default
            velocities zero; :meth:`set_state` sets all of x_0 in a context).
    """

    def __init__(self, file, effects, actuation_scale, initial_state):
        super().__init__()
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        parse_robot(file, plant)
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
