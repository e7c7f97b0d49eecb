"""The simulated plant: eq. (1) with the true uncertainty h."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class ControlAffinePlant(LeafSystem):
    """x_{t+1} = f(x_t) + g(x_t) (u_t + h(x_t)) (eq. 1), sampled every Ts.

    .. pydrake_system::

        name: ControlAffinePlant
        input_ports:
        - control
        output_ports:
        - state
        - disturbance

    ``state`` is the discrete state x_t (no direct feedthrough from
    ``control``); ``disturbance`` is h(x_t), for logging only. ``control`` is
    in the actuators' units, τ = S u (``model.actuation_scale``), as the
    controllers output it; the plant applies u = S⁻¹ τ.

    Args:
        model: A :class:`~drake_deepmpc.models.ControlAffineModel`; the plant
            starts at ``model.initial_state`` unless the context is changed;
            it must define ``h``.
    """

    def __init__(self, model):
        super().__init__()
        if not model.has_h:
            raise ValueError(
                f"ControlAffinePlant simulates eq. (1) with the model's h(x), and "
                f"{type(model).__name__} does not define h; allowed: a model "
                "with h, or your own plant system (the controller needs no h)"
            )
        self.model = model
        m = model.num_inputs
        self.DeclareVectorInputPort("control", m)
        state = self.DeclareDiscreteState(BasicVector(model.initial_state))
        self.DeclarePeriodicDiscreteUpdateEvent(model.time_step, 0.0, self._update)
        self.DeclareStateOutputPort("state", state)
        self.DeclareVectorOutputPort(
            "disturbance",
            m,
            self._calc_disturbance,
            prerequisites_of_calc={self.xd_ticket()},
        )

    def _update(self, context, discrete_state):
        x = context.get_discrete_state_vector().CopyToVector()
        u = self.model.from_actuation(self.get_input_port(0).Eval(context))
        discrete_state.set_value(self.model.true_dynamics(x, u))

    def _calc_disturbance(self, context, output):
        x = context.get_discrete_state_vector().CopyToVector()
        output.SetFromVector(np.asarray(self.model.h(x), dtype=float))
