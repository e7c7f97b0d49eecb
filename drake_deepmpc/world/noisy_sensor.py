"""Measurement noise between the plant and the controller."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem


class NoisySensor(LeafSystem):
    """x̃_t = x_t + v_t, v_t ~ N(0, diag(σ²)), drawn from the seed and t.

    .. pydrake_system::

        name: NoisySensor
        input_ports:
        - state
        output_ports:
        - measured_state

    ``measured_state`` is direct feedthrough of ``state``. The noise of sample
    k = round(t / Ts) comes from ``np.random.default_rng([seed, k])``: it is a
    function of the context's time alone (no generator lives on the system),
    so every rerun and every evaluation within a sample is bit-identical.

    Args:
        time_step: Ts [s].
        std: σ, one standard deviation per state (>= 0).
        seed: The noise seed.
    """

    def __init__(self, time_step, std, seed=0):
        super().__init__()
        self.time_step = float(time_step)
        self.std = np.asarray(std, dtype=float)
        if self.std.ndim != 1 or np.any(self.std < 0):
            raise ValueError(
                f"std={self.std.tolist()} is invalid; allowed: a list of numbers >= 0"
            )
        self.seed = int(seed)
        n = self.std.size
        state = self.DeclareVectorInputPort("state", n)
        self.DeclareVectorOutputPort(
            "measured_state",
            n,
            self._calc,
            prerequisites_of_calc={state.ticket(), self.time_ticket()},
        )

    def noise(self, step):
        """v_k of sample ``step``.

        Args:
            step: k, the sample (with the sensor's seed, it seeds the draw).
        """
        rng = np.random.default_rng([self.seed, int(step)])
        return self.std * rng.standard_normal(self.std.size)

    def measure(self, x, step):
        """x̃_k = x_k + v_k.

        Args:
            x: The true state x_k.
            step: k, the sample.
        """
        return np.asarray(x, dtype=float) + self.noise(step)

    def _calc(self, context, output):
        step = round(context.get_time() / self.time_step)
        output.SetFromVector(self.measure(self.get_input_port(0).Eval(context), step))
