"""What a real actuator adds to a MultibodyPlant's ideal one: friction and a
bias, in the actuators' own units."""

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_deepmpc.validation import require, require_length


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
        m = plant.num_actuators()
        self._viscous = _per_actuator("viscous_friction", viscous_friction, m)
        self._coulomb = _per_actuator("coulomb_friction", coulomb_friction, m)
        self._epsilon = float(smoothing_velocity)
        require(self._epsilon > 0, "smoothing_velocity", smoothing_velocity, "(0, inf)")
        self._bias = _per_actuator("bias", bias, m)
        state = self.DeclareVectorInputPort("state", plant.num_multibody_states())
        self.DeclareVectorOutputPort(
            "actuation_disturbance",
            plant.num_actuators(),
            self._calc,
            prerequisites_of_calc={state.ticket()},
        )

    def disturbance(self, x):
        """τ_d at the plant state x = [q; v].

        Args:
            x: The plant state [q; v].
        """
        v = self._Bt @ np.asarray(x, dtype=float)[self._nq :]
        return (
            -self._viscous * v - self._coulomb * np.tanh(v / self._epsilon) + self._bias
        )

    def _calc(self, context, output):
        output.SetFromVector(self.disturbance(self.get_input_port(0).Eval(context)))


def _per_actuator(name, values, num_actuators):
    """``values`` as an array of one entry per actuator (ValueError naming
    ``name`` otherwise: a shorter list is no broadcast)."""
    require_length(f"actuator_effects.{name}", values, num_actuators)
    return np.asarray(values, dtype=float)
