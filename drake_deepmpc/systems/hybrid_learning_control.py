"""The learned map plus a one-step observer on what it misses: the hybrid's
u^a."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class HybridLearningControl(LeafSystem):
    """u^a_t = clip(u^map_t − ŵ_t, ±u^a_max), and the input the map and the
    observer measure their disturbances against.

    .. pydrake_system::

        name: HybridLearningControl
        input_ports:
        - map_control
        - disturbance_estimate
        - control
        output_ports:
        - learning_control
        - observer_part
        - residual_control

    ``map_control`` is the learned map's u^map_t = −K_tᵀφ_j(x_t) (the
    :class:`~drake_deepmpc.systems.adaptive_output_layer.AdaptiveOutputLayer`'s
    ``learning_control``), ``disturbance_estimate`` the
    :class:`~drake_deepmpc.systems.disturbance_observer.DisturbanceObserver`'s
    ŵ_t, its estimate of what the map (updated at t) misses.
    ``learning_control`` is u^map_t − ŵ_t with each component clipped once,
    to [−u^a_max, u^a_max], so ||u^a_t||_inf <= u^a_max whatever the two
    parts are, and ``observer_part`` = u^a_t − u^map_t is what the observer
    adds after the clip. ``residual_control`` = u_t − u^map_t, with u_t the
    input applied (``control``): everything but the map's part. Fed to the
    layer as its ``mpc_control`` it makes eq. (14)'s ũ_{t−1} = u^map_{t−1} +
    h(x_{t−1}), the map's own error, so the map keeps learning h whatever the
    observer cancels; fed to the observer as its ``control`` it makes the
    observer's raw measurement that same error, of which the observer keeps
    what the map's update at t left (its ``map_correction`` input).

    ``learning_control`` and ``observer_part`` are direct feedthrough of the
    two parts; ``residual_control`` of ``control`` and ``map_control``, and
    whoever reads it stores it for the next sample, so no algebraic loop
    closes through u_t.

    Args:
        num_inputs: m.
        learning_authority: u^a_max.
    """

    def __init__(self, num_inputs, learning_authority):
        super().__init__()
        self.bound = float(learning_authority)
        m = num_inputs
        self._map = self.DeclareVectorInputPort("map_control", m)
        self._estimate = self.DeclareVectorInputPort("disturbance_estimate", m)
        self._control = self.DeclareVectorInputPort("control", m)
        parts = {self._map.ticket(), self._estimate.ticket()}
        self.DeclareVectorOutputPort(
            "learning_control",
            BasicVector(m),
            lambda context, out: out.SetFromVector(self._sum(context)),
            prerequisites_of_calc=parts,
        )
        self.DeclareVectorOutputPort(
            "observer_part",
            BasicVector(m),
            lambda context, out: out.SetFromVector(
                self._sum(context) - self._map.Eval(context)
            ),
            prerequisites_of_calc=parts,
        )
        self.DeclareVectorOutputPort(
            "residual_control",
            BasicVector(m),
            lambda context, out: out.SetFromVector(
                self._control.Eval(context) - self._map.Eval(context)
            ),
            prerequisites_of_calc={self._control.ticket(), self._map.ticket()},
        )

    def _sum(self, context):
        total = self._map.Eval(context) - self._estimate.Eval(context)
        return np.clip(total, -self.bound, self.bound)
