"""Drake's `QuadrotorPlant` as a scenario: the controller's model is the
plant itself (a :class:`~drake_deepmpc.models.drake_system.SystemModel`,
explicit Euler at Ts), the true plant the same quadrotor carrying a payload
(:class:`~drake_deepmpc.world.quadrotor_robot.QuadrotorRobot`), and each
rotor's thrust bounded to [0, ``max_thrust``]: rotors push, they do not
pull.
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.examples import QuadrotorPlant

from drake_deepmpc.models.drake_system import JACOBIANS, SystemModel
from drake_deepmpc.validation import require, require_length
from drake_deepmpc.world.quadrotor_robot import QuadrotorRobot

#: Drake's quadrotor state, in its order.
STATE_NAMES = (
    "x",
    "y",
    "z",
    "roll",
    "pitch",
    "yaw",
    "xdot",
    "ydot",
    "zdot",
    "roll_rate",
    "pitch_rate",
    "yaw_rate",
)
INPUT_NAMES = ("thrust_0", "thrust_1", "thrust_2", "thrust_3")


def _zeros():
    return [0.0] * len(STATE_NAMES)


@dataclass
class QuadrotorConfig:
    """Drake's quadrotor flown from x_0 to the point x^s."""

    time_step: float = 0.02  # Ts [s]
    initial_state: list[float] = field(default_factory=_zeros)  # x_0
    state_setpoint: list[float] = field(default_factory=_zeros)  # x^s
    state_lower: list[float] = field(default_factory=list)  # X
    state_upper: list[float] = field(default_factory=list)
    # Each rotor's thrust u_i ∈ [0, max_thrust] [N] (hover is m·g/4 = 1.90 N).
    max_thrust: float = 4.0
    # The true mass over the model's (a payload the model does not know).
    mass_scale: float = 1.2
    # The model's derivatives (SystemModel): None, the fastest the plant allows.
    jacobians: str | None = None

    def validate(self, prefix="model."):
        """ValueError naming the field unless the fields are usable."""
        require(self.time_step > 0, f"{prefix}time_step", self.time_step, "(0, inf)")
        for name in ("initial_state", "state_setpoint", "state_lower", "state_upper"):
            require_length(f"{prefix}{name}", getattr(self, name), len(STATE_NAMES))
        require(self.max_thrust > 0, f"{prefix}max_thrust", self.max_thrust, "(0, inf)")
        require(self.mass_scale > 0, f"{prefix}mass_scale", self.mass_scale, "(0, inf)")
        require(
            self.jacobians is None or self.jacobians in JACOBIANS,
            f"{prefix}jacobians",
            self.jacobians,
            f"null or one of {JACOBIANS}",
        )

    def make_model(self) -> SystemModel:
        """The controller's model: Drake's default quadrotor (built from its
        class, so the model pickles)."""
        m = len(INPUT_NAMES)
        return SystemModel(
            QuadrotorPlant,
            time_step=self.time_step,
            state_lower=self.state_lower,
            state_upper=self.state_upper,
            input_lower=np.zeros(m),
            input_upper=np.full(m, self.max_thrust),
            initial_state=self.initial_state,
            state_setpoint=self.state_setpoint,
            jacobians=self.jacobians,
            state_names=STATE_NAMES,
            input_names=INPUT_NAMES,
        )

    def make_plant(self, model) -> QuadrotorRobot:
        """A fresh simulated quadrotor for one closed loop."""
        return QuadrotorRobot(self.mass_scale)
