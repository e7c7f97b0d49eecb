"""The paper's skid-steer robot in a crop row (§6, eq. 18), forward-Euler.

State s = [x, y, θ, v, ω]: position along the lane, cross-track error,
heading, speed relative to the reference speed v_r, and angular rate.
Input u = [F_L, F_R], the left and right wheel forces.
Forward Euler keeps the form of eq. (1): f(s) = s + Ts·a(s) and g = Ts·B.
"""

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from drake_deepmpc.models.control_affine import ControlAffineModel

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

    #: The fields that describe the plant, not the robot model.
    PLANT_FIELDS = ("disturbance_jump", "disturbance_jump_sample")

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
        for name in ("state_lower", "state_upper", "initial_state"):
            value = list(getattr(self, name))
            if len(value) != len(STATE_NAMES):
                raise ValueError(
                    f"{prefix}{name}={value!r} is invalid; allowed: a list of "
                    f"{len(STATE_NAMES)} numbers"
                )


def make_skid_steer(config: SkidSteerConfig):
    """The :class:`SkidSteerRobot` a :class:`SkidSteerConfig` describes (the
    plant's jump, ``PLANT_FIELDS``, is :class:`DisturbanceJumpPlant`'s)."""
    # The config's other fields are the robot's keyword arguments, one for one.
    fields = dataclasses.asdict(config)
    for name in SkidSteerConfig.PLANT_FIELDS:
        del fields[name]
    return SkidSteerRobot(**fields)


_PAPER = SkidSteerConfig()


class SkidSteerRobot(ControlAffineModel):
    """Eq. (18) of the paper, discretized with forward Euler.

    The defaults are :class:`SkidSteerConfig`'s, the paper's values.

    Args:
        mass: M [kg].
        inertia: I [kg m²].
        wheel_distance: b [m].
        reference_speed: v_r [m/s].
        time_step: Ts [s].
        force_max: u_max [N], the bound on |F_L| and |F_R|.
        state_lower: Lower corner of X.
        state_upper: Upper corner of X.
        initial_state: s_0.
        disturbance_scale: h = −scale·R(s) (1: the paper's rolling resistance).
        disturbance_sine_amplitude: a [N] of h += a·sin(ω·x)·[1, −1].
        disturbance_sine_frequency: ω [rad/m].

    The set-point is s_e = [0, 0, 0, -v_r, 0] (the robot at rest at the end of
    the lane) with u^s = 0. The rolling resistance R of §6 gives h(s) = -R(s).
    """

    def __init__(
        self,
        *,
        mass=_PAPER.mass,
        inertia=_PAPER.inertia,
        wheel_distance=_PAPER.wheel_distance,
        reference_speed=_PAPER.reference_speed,
        time_step=_PAPER.time_step,
        force_max=_PAPER.force_max,
        state_lower=tuple(_PAPER.state_lower),
        state_upper=tuple(_PAPER.state_upper),
        initial_state=tuple(_PAPER.initial_state),
        disturbance_scale=_PAPER.disturbance_scale,
        disturbance_sine_amplitude=_PAPER.disturbance_sine_amplitude,
        disturbance_sine_frequency=_PAPER.disturbance_sine_frequency,
    ):
        SkidSteerConfig(
            mass=mass,
            inertia=inertia,
            wheel_distance=wheel_distance,
            reference_speed=reference_speed,
            time_step=time_step,
            force_max=force_max,
            state_lower=list(state_lower),
            state_upper=list(state_upper),
            initial_state=list(initial_state),
            disturbance_scale=disturbance_scale,
            disturbance_sine_amplitude=disturbance_sine_amplitude,
            disturbance_sine_frequency=disturbance_sine_frequency,
        ).validate(prefix="")
        self.mass = float(mass)
        self.inertia = float(inertia)
        self.wheel_distance = float(wheel_distance)
        self.reference_speed = float(reference_speed)
        self.disturbance_scale = float(disturbance_scale)
        self.disturbance_sine_amplitude = float(disturbance_sine_amplitude)
        self.disturbance_sine_frequency = float(disturbance_sine_frequency)
        self._B = np.array(
            [
                [0.0, 0.0],
                [0.0, 0.0],
                [0.0, 0.0],
                [1.0 / self.mass, 1.0 / self.mass],
                [
                    -self.wheel_distance / self.inertia,
                    self.wheel_distance / self.inertia,
                ],
            ]
        )
        self._g = time_step * self._B
        self._g_pinv = np.linalg.pinv(self._g)
        # g's nonzero entries, the rows of v and ω, for the scalar steps.
        self._input_gains = self._g[3:].ravel().tolist()
        # The Euler step's Jacobian entries that do not depend on the state.
        self._A_constant = np.eye(5)
        self._A_constant[2, 4] = time_step
        super().__init__(
            time_step=time_step,
            state_lower=state_lower,
            state_upper=state_upper,
            u_max=force_max,
            initial_state=initial_state,
            state_setpoint=[0.0, 0.0, 0.0, -self.reference_speed, 0.0],
            input_setpoint=[0.0, 0.0],
            state_names=STATE_NAMES,
            input_names=INPUT_NAMES,
        )

    def drift(self, s):
        """The continuous-time drift a(s) of eq. (18)."""
        _, _, theta, v, omega = s
        speed = v + self.reference_speed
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
        # 1·(−R) keeps the paper's values bit for bit.
        h = -self.disturbance_scale * self.rolling_resistance(x)
        if self.disturbance_sine_amplitude == 0:
            return h  # not h + 0: the paper's values stay bit for bit
        wave = self.disturbance_sine_amplitude * np.sin(
            self.disturbance_sine_frequency * x[0]
        )
        return h + wave * np.array([1.0, -1.0])

    def nominal_dynamics_batch(self, X, U):
        """Vectorized f̄ over the rows of X and U."""
        theta = X[:, 2]
        speed = X[:, 3] + self.reference_speed
        return self._euler_step(X, U, speed, np.cos(theta), np.sin(theta))

    def _euler_step(self, X, U, speed, c, s):
        drift = np.zeros(X.shape)
        drift[:, 0] = speed * c
        drift[:, 1] = speed * s
        drift[:, 2] = X[:, 4]
        return X + self.time_step * drift + U @ self._g.T

    def nominal_linearization_batch(self, X, U):
        """(f̄, A, B) over the rows of X and U, each sine, cosine and speed
        once (the real-time MPC's hot path)."""
        theta = X[:, 2]
        speed = X[:, 3] + self.reference_speed
        c, s = np.cos(theta), np.sin(theta)
        return (self._euler_step(X, U, speed, c, s), *self._jacobians(speed, c, s))

    def nominal_rollout(self, x, inputs):
        """The Euler steps in scalar arithmetic (a fraction of the cost of
        one array operation per step)."""
        px, py, theta, v, omega = np.asarray(x, dtype=float).tolist()
        Ts, vr = self.time_step, self.reference_speed
        g30, g31, g40, g41 = self._input_gains
        cos, sin = math.cos, math.sin
        states = [px, py, theta, v, omega]
        for u0, u1 in np.asarray(inputs, dtype=float).tolist():
            speed = v + vr
            px, py, theta, v, omega = (
                px + Ts * (speed * cos(theta)),
                py + Ts * (speed * sin(theta)),
                theta + Ts * omega,
                v + (g30 * u0 + g31 * u1),
                omega + (g40 * u0 + g41 * u1),
            )
            states += (px, py, theta, v, omega)
        return np.array(states).reshape(-1, 5)

    def nominal_jacobians(self, x, u):
        """Analytic (A, B) of the Euler step."""
        A, B = self.nominal_jacobians_batch(np.atleast_2d(x), np.atleast_2d(u))
        return A[0], B[0]

    def nominal_jacobians_batch(self, X, U):
        """Analytic A (K, 5, 5) and B (K, 5, 2) over the rows of X and U."""
        theta = X[:, 2]
        speed = X[:, 3] + self.reference_speed
        return self._jacobians(speed, np.cos(theta), np.sin(theta))

    def _jacobians(self, speed, c, s):
        K = speed.shape[0]
        Ts_speed = self.time_step * speed
        # Broadcast copies: a fraction of np.tile's cost on the MPC's hot path.
        A = np.empty((K, 5, 5))
        A[:] = self._A_constant
        # (Ts·speed)·sin θ, in this order, keeps the paper run bit for bit.
        A[:, 0, 2] = -Ts_speed * s
        A[:, 0, 3] = self.time_step * c
        A[:, 1, 2] = Ts_speed * c
        A[:, 1, 3] = self.time_step * s
        B = np.empty((K, 5, 2))
        B[:] = self._g
        return A, B

    def nominal_hessians_batch(self, X, U, weights):
        """Analytic Σ_k w_k ∇²f̄_k (K, 7, 7): only the x and y rows of the
        Euler step are nonlinear, Ts·(v + v_r)·(cos θ, sin θ), in θ and v."""
        X, W = np.atleast_2d(X), np.atleast_2d(weights)
        theta, speed = X[:, 2], X[:, 3] + self.reference_speed
        c, s = np.cos(theta), np.sin(theta)
        Ts = self.time_step
        H = np.zeros((X.shape[0], 7, 7))
        H[:, 2, 2] = -Ts * speed * (W[:, 0] * c + W[:, 1] * s)
        H[:, 2, 3] = H[:, 3, 2] = Ts * (W[:, 1] * c - W[:, 0] * s)
        return H
