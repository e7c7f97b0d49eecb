"""What a real actuator adds to a MultibodyPlant's ideal one: friction and a
bias, in the actuators' own units."""

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_deepmpc.validation import require


@dataclass
class ActuatorEffectsConfig:
    """Matched effects of a real actuator, one entry per actuator (empty:
    none): τ_d = −b v − c tanh(v/ε) + τ_bias on the actuated joints."""

    viscous_friction: list[float] = field(default_factory=list)  # b
    coulomb_friction: list[float] = field(default_factory=list)  # c
    smoothing_velocity: float = 0.05  # ε [m/s or rad/s]
    bias: list[float] = field(default_factory=list)  # τ_bias

    def validate(self, prefix="model.actuator_effects."):
        """ValueError naming the field unless the effects are usable."""
        require(
            self.smoothing_velocity > 0,
            f"{prefix}smoothing_velocity",
            self.smoothing_velocity,
            "(0, inf)",
        )
        for name in ("viscous_friction", "coulomb_friction"):
            value = list(getattr(self, name))
            require(
                all(v >= 0 for v in value),
                f"{prefix}{name}",
                value,
                "empty or entries >= 0, one per actuator",
            )

    def check_actuators(self, count, prefix="model.actuator_effects."):
        """ValueError unless each list is empty or has ``count`` entries."""
        for name in ("viscous_friction", "coulomb_friction", "bias"):
            value = list(getattr(self, name))
            require(
                len(value) in (0, count),
                f"{prefix}{name}",
                value,
                f"empty or a list of {count} numbers (one per actuator)",
            )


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
