"""The paper's skid-steer robot in a crop row (§6, eq. 18), forward-Euler.

State s = [x, y, θ, v, ω]: position along the lane, cross-track error,
heading, speed relative to the reference speed v_r, and angular rate.
Input u = [F_L, F_R], the left and right wheel forces.
Forward Euler keeps the form of eq. (1): f(s) = s + Ts·a(s) and g = Ts·B.
"""

from __future__ import annotations

import numpy as np

from drake_deepmpc.models.control_affine import ControlAffineModel


class SkidSteerRobot(ControlAffineModel):
    """Eq. (18) of the paper, discretized with forward Euler.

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

    The set-point is s_e = [0, 0, 0, -v_r, 0] (the robot at rest at the end of
    the lane) with u^s = 0. The rolling resistance R of §6 gives h(s) = -R(s).
    """

    def __init__(
        self,
        *,
        mass=15.0,
        inertia=0.1,
        wheel_distance=0.1,
        reference_speed=0.8,
        time_step=0.05,
        force_max=10.0,
        state_lower=(-2.0, -0.5, -np.pi / 2, -1.5, -3.0),
        state_upper=(1.0, 0.5, np.pi / 2, 1.5, 3.0),
        initial_state=(-1.0, -0.25, np.pi / 4, 0.0, -np.pi / 8),
    ):
        for name, value in [
            ("mass", mass),
            ("inertia", inertia),
            ("wheel_distance", wheel_distance),
        ]:
            if value <= 0:
                raise ValueError(f"{name}={value} must be > 0")
        self.mass = float(mass)
        self.inertia = float(inertia)
        self.wheel_distance = float(wheel_distance)
        self.reference_speed = float(reference_speed)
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
        super().__init__(
            time_step=time_step,
            state_lower=state_lower,
            state_upper=state_upper,
            u_max=force_max,
            initial_state=initial_state,
            state_setpoint=[0.0, 0.0, 0.0, -self.reference_speed, 0.0],
            input_setpoint=[0.0, 0.0],
            state_names=["x [m]", "y [m]", "θ [rad]", "v [m/s]", "ω [rad/s]"],
            input_names=["F_L [N]", "F_R [N]"],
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
        return -self.rolling_resistance(x)

    def nominal_dynamics_batch(self, X, U):
        """Vectorized f̄ over the rows of X and U."""
        theta, v = X[:, 2], X[:, 3]
        speed = v + self.reference_speed
        drift = np.zeros_like(X)
        drift[:, 0] = speed * np.cos(theta)
        drift[:, 1] = speed * np.sin(theta)
        drift[:, 2] = X[:, 4]
        return X + self.time_step * drift + U @ self._g.T

    def nominal_jacobians(self, x, u):
        """Analytic (A, B) of the Euler step."""
        A, B = self.nominal_jacobians_batch(np.atleast_2d(x), np.atleast_2d(u))
        return A[0], B[0]

    def nominal_jacobians_batch(self, X, U):
        """Analytic A (K, 5, 5) and B (K, 5, 2) over the rows of X and U."""
        K = X.shape[0]
        theta, v = X[:, 2], X[:, 3]
        speed = v + self.reference_speed
        Ts = self.time_step
        A = np.broadcast_to(np.eye(5), (K, 5, 5)).copy()
        A[:, 0, 2] = -Ts * speed * np.sin(theta)
        A[:, 0, 3] = Ts * np.cos(theta)
        A[:, 1, 2] = Ts * speed * np.cos(theta)
        A[:, 1, 3] = Ts * np.sin(theta)
        A[:, 2, 4] = Ts
        B = np.broadcast_to(self._g, (K, 5, 2)).copy()
        return A, B
