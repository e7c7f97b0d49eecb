"""The paper's skid-steer robot in a crop row (§6, eq. 18), forward-Euler.

State s = [x, y, θ, v, ω]: position along the lane, cross-track error,
heading, speed relative to the reference speed v_r, and angular rate.
Input u = [F_L, F_R], the left and right wheel forces.
Forward Euler keeps the form of eq. (1): f(s) = s + Ts·a(s) and g = Ts·B.
"""

import copy
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from drake_deepmpc.models.control_affine import ControlAffineModel
from drake_deepmpc.validation import require

STATE_NAMES = ["x [m]", "y [m]", "θ [rad]", "v [m/s]", "ω [rad/s]"]
INPUT_NAMES = ["F_L [N]", "F_R [N]"]


@dataclass
class SkidSteerConfig:
    """The robot of §6 (eq. 18); the defaults are the paper's values."""

    mass: float = 15.0  # M [kg]
    inertia: float = 0.1  # I [kg m²]
    wheel_distance: float = 0.1  # b [m]
    reference_speed: float = 0.8  # v_r [m/s]
    time_step: float = 0.05  # Ts [s]
    force_max: float = 10.0  # u_max: F_L, F_R in [−10, 10] N
    #                                      x     y     θ         v     ω
    state_lower: list[float] = field(
        default_factory=lambda: [-2.0, -0.5, -math.pi / 2, -1.5, -3.0]
    )
    state_upper: list[float] = field(
        default_factory=lambda: [1.0, 0.5, math.pi / 2, 1.5, 3.0]
    )
    initial_state: list[float] = field(
        default_factory=lambda: [-1.0, -0.25, math.pi / 4, 0.0, -math.pi / 8]
    )
    # The true uncertainty is this times §6's, h = −scale·R(s) (1: the paper).
    disturbance_scale: float = 1.0
    # A disturbance that changes quickly along the lane, opposite on the two
    # tracks: h(s) += a·sin(ω·x)·[1, −1] (a = 0: the paper's h).
    disturbance_sine_amplitude: float = 0.0  # a [N]
    disturbance_sine_frequency: float = 12.0  # ω [rad/m]
    # A jump of the true plant's h at sample k_j: h += Δ from t = k_j·Ts on
    # (empty: none). h(s) cannot see time, so the plant applies it
    # (DisturbanceJumpPlant), not the robot model.
    disturbance_jump: list[float] = field(default_factory=list)  # Δ [N]
    disturbance_jump_sample: int = 50  # k_j
    # What the actuators do to the command before the robot feels it, which
    # the controller's model does not know (the plant's ActuatorDynamics):
    # u_{k−d} is applied at sample k (zeros before), then lagged,
    # v_k = a v_{k−1} + (1 − a) u_{k−d} with a = exp(−Ts/τ) (τ = 0: none).
    input_delay: int = 0  # d [samples]
    input_lag: float = 0.0  # τ [s]

    def validate(self, prefix="model."):
        """ValueError naming the field unless the robot can be built."""
        for name in ("mass", "inertia", "wheel_distance", "time_step", "force_max"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(
                    f"{prefix}{name}={value!r} is invalid; allowed: (0, inf)"
                )
        for name in (
            "disturbance_scale",
            "disturbance_sine_amplitude",
            "disturbance_sine_frequency",
        ):
            value = getattr(self, name)
            if not 0 <= value < math.inf:
                raise ValueError(
                    f"{prefix}{name}={value!r} is invalid; allowed: [0, inf)"
                )
        jump = list(self.disturbance_jump)
        if len(jump) not in (0, len(INPUT_NAMES)) or not np.all(np.isfinite(jump)):
            raise ValueError(
                f"{prefix}disturbance_jump={jump!r} is invalid; allowed: empty (no "
                f"jump) or a list of {len(INPUT_NAMES)} finite numbers"
            )
        if not self.disturbance_jump_sample >= 0:
            raise ValueError(
                f"{prefix}disturbance_jump_sample={self.disturbance_jump_sample!r} "
                "is invalid; allowed: an integer >= 0"
            )
        require(
            isinstance(self.input_delay, int) and self.input_delay >= 0,
            f"{prefix}input_delay",
            self.input_delay,
            "an integer >= 0",
        )
        require(
            0 <= self.input_lag < math.inf,
            f"{prefix}input_lag",
            self.input_lag,
            "[0, inf) (τ [s]; 0: no lag)",
        )
        for name in ("state_lower", "state_upper", "initial_state"):
            value = list(getattr(self, name))
            if len(value) != len(STATE_NAMES):
                raise ValueError(
                    f"{prefix}{name}={value!r} is invalid; allowed: a list of "
                    f"{len(STATE_NAMES)} numbers"
                )


def make_skid_steer(config: SkidSteerConfig):
    """The :class:`SkidSteerRobot` a :class:`SkidSteerConfig` describes (its
    ``disturbance_jump`` is the plant's, :class:`DisturbanceJumpPlant`'s)."""
    return SkidSteerRobot(config)


class SkidSteerRobot(ControlAffineModel):
    """Eq. (18) of the paper, discretized with forward Euler: f(s) = s +
    Ts·a(s), g = Ts·B, h(s) = −R(s) (§6's rolling resistance, scaled, plus
    the optional wave), written once. Everything the controller evaluates
    (f̄'s batches and rollouts, its Jacobians, the linearization, the exact
    SQP's Hessians) is the base class's, compiled from a symbolic trace of f
    and g, as for any user's model.

    The set-point is s_e = [0, 0, 0, -v_r, 0] (the robot at rest at the end of
    the lane) with u^s = 0.

    Args:
        config: A :class:`SkidSteerConfig` (default: the paper's robot). Its
            ``disturbance_jump`` is not the robot's: h(s) cannot see time, so
            the plant (:class:`DisturbanceJumpPlant`) applies it.
        **changes: Fields of ``config`` to replace, as with
            ``dataclasses.replace`` (e.g. ``initial_state=x0``).
    """

    def __init__(self, config: SkidSteerConfig | None = None, **changes):
        # A copy: the robot does not change when the caller's config does.
        config = copy.deepcopy(config or SkidSteerConfig())
        self.config = dataclasses.replace(config, **changes)
        self.config.validate(prefix="")
        c = self.config
        B = np.zeros((5, 2))
        B[3] = 1.0 / c.mass
        B[4] = [-c.wheel_distance / c.inertia, c.wheel_distance / c.inertia]
        self._g = c.time_step * B
        self._g_pinv = np.linalg.pinv(self._g)
        super().__init__(
            time_step=c.time_step,
            state_lower=c.state_lower,
            state_upper=c.state_upper,
            u_max=c.force_max,
            initial_state=c.initial_state,
            state_setpoint=[0.0, 0.0, 0.0, -c.reference_speed, 0.0],
            input_setpoint=[0.0, 0.0],
            state_names=STATE_NAMES,
            input_names=INPUT_NAMES,
        )

    def drift(self, s):
        """The continuous-time drift a(s) of eq. (18)."""
        _, _, theta, v, omega = s
        speed = v + self.config.reference_speed
        zero = 0.0 * v
        return np.array(
            [speed * np.cos(theta), speed * np.sin(theta), omega, zero, zero]
        )

    def f(self, x):
        return np.asarray(x) + self.time_step * self.drift(x)

    def g(self, x):
        return self._g

    def g_pinv(self, x):
        """g is constant: its left inverse is computed once."""
        return self._g_pinv

    def rolling_resistance(self, s):
        """R(s) of §6."""
        x, y, theta, v, omega = s
        return np.array(
            [
                -2.0 * np.cos(theta) + omega * y - v * theta + omega,
                2.0 * (1.0 - np.sin(theta)) + x * v - y - 0.5 * y**2,
            ]
        )

    def h(self, x):
        c = self.config
        h = -c.disturbance_scale * self.rolling_resistance(x)
        if c.disturbance_sine_amplitude == 0:
            return h  # no wave: no sine to evaluate
        wave = c.disturbance_sine_amplitude * np.sin(
            c.disturbance_sine_frequency * x[0]
        )
        return h + wave * np.array([1.0, -1.0])
