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
from drake_deepmpc.validation import require, require_length

STATE_NAMES = ["x [m]", "y [m]", "θ [rad]", "v [m/s]", "ω [rad/s]"]
INPUT_NAMES = ["F_L [N]", "F_R [N]"]


@dataclass
class SkidSteerParameters:
    """The model of §6 (eq. 18); the defaults are the paper's values. An
    experiment's skid-steer config adds the fields only its plant has."""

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

    def validate(self, prefix="model."):
        """ValueError naming the field unless the robot can be built.

        Args:
            prefix: What the error puts before the field's name.

        Raises:
            ValueError: naming the first field out of its range.
        """
        for name in ("mass", "inertia", "wheel_distance", "time_step", "force_max"):
            value = getattr(self, name)
            require(value > 0, f"{prefix}{name}", value, "(0, inf)")
        for name in (
            "disturbance_scale",
            "disturbance_sine_amplitude",
            "disturbance_sine_frequency",
        ):
            value = getattr(self, name)
            require(0 <= value < math.inf, f"{prefix}{name}", value, "[0, inf)")
        for name in ("state_lower", "state_upper", "initial_state"):
            require_length(f"{prefix}{name}", getattr(self, name), len(STATE_NAMES))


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
        config: :class:`SkidSteerParameters`, or an experiment's
            ``SkidSteerConfig`` (default: the paper's robot); the fields
            that only the plant has are not the model's.
        **changes: Fields of ``config`` to replace, as with
            ``dataclasses.replace`` (e.g. ``initial_state=x0``).
    """

    def __init__(self, config: SkidSteerParameters | None = None, **changes):
        # A copy: the robot does not change when the caller's config does.
        config = copy.deepcopy(config or SkidSteerParameters())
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
        """The continuous-time drift a(s) of eq. (18).

        Args:
            s: The state (x, y, θ, v, ω).
        """
        # As Python floats (or the Expressions of a trace): numpy's scalar
        # arithmetic is the same IEEE operations at several times the cost.
        _, _, theta, v, omega = np.asarray(s).tolist()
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
        """g is constant: its left inverse is computed once.

        Args:
            x: The state (unused: g does not depend on it).
        """
        return self._g_pinv

    def rolling_resistance(self, s):
        """R(s) of §6.

        Args:
            s: The state (x, y, θ, v, ω).
        """
        x, y, theta, v, omega = np.asarray(s).tolist()  # as in drift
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
