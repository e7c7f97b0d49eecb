"""The simulated plant: eq. (1) with the true uncertainty h."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_deepmpc.models.control_affine import ControlAffineModel
from drake_deepmpc.systems.context_scratch import declare_model_scratch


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
    ``control``); ``disturbance`` is h(x_t), for logging and a study's
    oracle. ``control`` is in the actuators' units, τ = S u
    (``model.actuation_scale``), as the controllers output it; the plant
    applies u = S⁻¹ τ.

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
        self._model = declare_model_scratch(self, model)
        # Eq. (1) takes the h(x_t) the ``disturbance`` output computed (a
        # loop logs it at t_k, before the update): h is not evaluated twice a
        # sample. A model with a true_dynamics of its own computes its own.
        self._reuses_h = (
            type(model).true_dynamics is ControlAffineModel.true_dynamics
        )
        m = model.num_inputs
        self._control_port = self.DeclareVectorInputPort("control", m)
        state = self.DeclareDiscreteState(BasicVector(model.initial_state))
        self.DeclarePeriodicDiscreteUpdateEvent(model.time_step, 0.0, self._update)
        self.DeclareStateOutputPort("state", state)
        self._disturbance_port = self.DeclareVectorOutputPort(
            "disturbance",
            m,
            self._calc_disturbance,
            prerequisites_of_calc=self._disturbance_tickets(),
        )

    def _disturbance_tickets(self):
        return {self.xd_ticket()}

    def _jump(self, context):
        """What adds to h at the context's time (none here)."""
        return 0.0

    def _update(self, context, discrete_state):
        x = context.get_discrete_state_vector().CopyToVector()
        u = self.model.from_actuation(self._control_port.Eval(context))
        model = self._model(context)
        if self._reuses_h:
            h = self._disturbance_port.Eval(context)
            x_next = model.true_dynamics(x, u, h)
        else:
            x_next = model.true_dynamics(x, u + self._jump(context))
        discrete_state.set_value(x_next)

    def _calc_disturbance(self, context, output):
        x = context.get_discrete_state_vector().CopyToVector()
        h = np.asarray(self._model(context).h(x), dtype=float) + self._jump(context)
        output.SetFromVector(h)


class DisturbanceJumpPlant(ControlAffinePlant):
    """Eq. (1) whose disturbance jumps at sample k_j: x_{t+1} = f(x_t) +
    g(x_t) (u_t + h(x_t) + Δ·[t ≥ k_j]).

    .. pydrake_system::

        name: DisturbanceJumpPlant
        input_ports:
        - control
        output_ports:
        - state
        - disturbance

    The ports are :class:`ControlAffinePlant`'s; ``disturbance`` includes Δ
    from k_j on.

    h(x) cannot see time, so the jump lives here, where the context's time
    is at hand.

    Args:
        model: As for :class:`ControlAffinePlant`.
        jump: Δ, one entry per input (in the model's units).
        jump_sample: k_j >= 0.

    Raises:
        ValueError: if ``jump`` is not finite with one entry per input, or
            ``jump_sample`` is not an integer >= 0.
    """

    def __init__(self, model, jump, jump_sample):
        jump = np.asarray(jump, dtype=float)
        if jump.shape != (model.num_inputs,) or not np.all(np.isfinite(jump)):
            raise ValueError(
                f"jump={jump.tolist()!r} is invalid; allowed: a list of "
                f"{model.num_inputs} finite numbers"
            )
        if not (int(jump_sample) == jump_sample and jump_sample >= 0):
            raise ValueError(
                f"jump_sample={jump_sample!r} is invalid; allowed: an integer >= 0"
            )
        super().__init__(model)
        self.jump, self.jump_sample = jump, int(jump_sample)

    def _disturbance_tickets(self):
        return {self.xd_ticket(), self.time_ticket()}

    def _jump(self, context):
        # The sample index, not t >= k_j·Ts: k·Ts need not round to the
        # event time the Simulator computed.
        sample = round(context.get_time() / self.model.time_step)
        return self.jump if sample >= self.jump_sample else 0.0 * self.jump
