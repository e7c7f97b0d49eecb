"""Drake's quadrotor as a true plant: `QuadrotorPlant` heavier than its
model."""

from __future__ import annotations

import numpy as np
from pydrake.examples import QuadrotorPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource


def heavier_quadrotor(mass_scale):
    """Drake's default `QuadrotorPlant` with its mass times ``mass_scale``
    (a payload); arm length, inertia and rotor constants unchanged.

    Args:
        mass_scale: The factor on the mass.
    """
    nominal = QuadrotorPlant()
    return QuadrotorPlant(
        mass_scale * nominal.m(),
        nominal.length(),
        nominal.inertia(),
        nominal.force_constant(),
        nominal.moment_constant(),
    )


class QuadrotorRobot(Diagram):
    """The true plant of the quadrotor scenario.

    .. pydrake_system::

        name: QuadrotorRobot
        input_ports:
        - control
        output_ports:
        - state
        - disturbance

    ``control`` is the four rotor thrusts [N]; ``state`` is Drake's
    quadrotor state x = [position, roll-pitch-yaw, their rates] (12);
    ``disturbance`` is zero: the extra mass changes the response to u
    itself, so eq. (1)'s h is not a function of x alone (as for
    ``MultibodyRobot``'s ``link_mass_scale``). No geometry: Drake's
    `QuadrotorGeometry` loads its mesh from the drake_models package, a
    download; recordings draw the quadrotor from the logged states.

    Its only continuous state is the quadrotor's x, which
    ``closed_loop.set_initial_state`` sets.

    Args:
        mass_scale: The true mass over the model's (Drake's 0.775 kg).
    """

    def __init__(self, mass_scale):
        super().__init__()
        builder = DiagramBuilder()
        plant = builder.AddNamedSystem("quadrotor", heavier_quadrotor(mass_scale))
        zero = builder.AddNamedSystem(
            "no_matched_disturbance", ConstantVectorSource(np.zeros(4))
        )
        builder.ExportInput(plant.get_input_port(0), "control")
        builder.ExportOutput(plant.get_output_port(0), "state")
        builder.ExportOutput(zero.get_output_port(), "disturbance")
        builder.BuildInto(self)
        self._plant = plant

    def plant(self):
        """The `QuadrotorPlant`."""
        return self._plant
