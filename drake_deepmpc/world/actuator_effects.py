"""What a real actuator adds to a MultibodyPlant's ideal one: friction and a
bias, in the actuators' own units."""

import numpy as np
from pydrake.systems.framework import LeafSystem


class ActuatorEffects(LeafSystem):
    """τ_d = −b ⊙ v_a − c ⊙ tanh(v_a / ε) + τ_bias, with v_a = Bᵀv the
    actuated joints' velocities: viscous and (smoothed) Coulomb friction and
    a constant bias, one entry per actuator. Added to the plant's actuation,
    it is a matched uncertainty (eq. 1's h, in newtons or newton-metres)
    that the controller's model of the same plant does not have.

    .. pydrake_system::

        name: ActuatorEffects
        input_ports:
        - state
        output_ports:
        - actuation_disturbance

    Args:
        plant: The finalized `MultibodyPlant` (its actuation matrix B).
        viscous_friction: b [N·s/m or N·m·s/rad] per actuator.
        coulomb_friction: c [N or N·m] per actuator.
        smoothing_velocity: ε [m/s or rad/s] of tanh(v/ε), > 0.
        bias: τ_bias [N or N·m] per actuator.
    """

    def __init__(
        self, plant, viscous_friction, coulomb_friction, smoothing_velocity, bias
    ):
        super().__init__()
        self._Bt = plant.MakeActuationMatrix().T
        self._nq = plant.num_positions()
        self._viscous = np.asarray(viscous_friction, dtype=float)
        self._coulomb = np.asarray(coulomb_friction, dtype=float)
        self._epsilon = float(smoothing_velocity)
        self._bias = np.asarray(bias, dtype=float)
        state = self.DeclareVectorInputPort("state", plant.num_multibody_states())
        self.DeclareVectorOutputPort(
            "actuation_disturbance",
            plant.num_actuators(),
            self._calc,
            prerequisites_of_calc={state.ticket()},
        )

    def disturbance(self, x):
        """τ_d at the plant state x = [q; v]."""
        v = self._Bt @ np.asarray(x, dtype=float)[self._nq :]
        return (
            -self._viscous * v - self._coulomb * np.tanh(v / self._epsilon) + self._bias
        )

    def _calc(self, context, output):
        output.SetFromVector(self.disturbance(self.get_input_port(0).Eval(context)))
