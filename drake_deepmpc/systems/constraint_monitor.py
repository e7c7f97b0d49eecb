"""Watches the closed loop's constraints x_t ∈ X and u_t ∈ U, whatever the
solver reports."""

from __future__ import annotations

import numpy as np
from pydrake.common.containers import namedview

from drake_deepmpc.numerics import all_finite
from drake_deepmpc.systems.sampled_system import SampledSystem

#: The ``constraint_diagnostics`` output port: ``state_violation`` (the largest
#: excursion of x_t outside X, 0 inside), ``input_violation`` (the largest
#: excursion of u_t outside the box U, 0 inside), and ``state_violations`` /
#: ``input_violations`` (the samples so far, this one included, with x outside
#: X / u outside U).
ConstraintDiagnostics = namedview(
    "ConstraintDiagnostics",
    ["state_violation", "input_violation", "state_violations", "input_violations"],
)


def input_violation(model, u) -> float:
    """The largest excursion of u outside U = [input_lower, input_upper]
    (||u||_inf − u_max for the symmetric box), 0 inside (NaN for a
    non-finite u).

    Args:
        model: The :class:`~drake_deepmpc.models.ControlAffineModel` whose
            box U is checked.
        u: The input, in the model's units.
    """
    u = np.asarray(u, dtype=float)
    if not all_finite(u):
        return np.nan
    excursion = np.maximum(model.input_lower - u, u - model.input_upper)
    return float(max(excursion.max(), 0.0))


def _violated(excursion):
    # A NaN excursion (a non-finite x or u) is outside the set too.
    return not excursion <= 0.0


class ConstraintMonitor(SampledSystem):
    """Reports whether x_t ∈ X and u_t ∈ U, sample by sample, and counts the
    samples that were not.

    .. pydrake_system::

        name: ConstraintMonitor
        input_ports:
        - state
        - control
        output_ports:
        - constraint_diagnostics

    An MPC that reports success can still drive the plant out of X, e.g.
    with a model whose input sign is wrong: this system says so.
    ``constraint_diagnostics`` is a :data:`ConstraintDiagnostics`; it is
    direct feedthrough of ``state`` and ``control``, so at t it describes
    x_t and u_t, and its counts cover the samples 0..t, the current one
    included (the periodic update, every Ts from 0, adds the current
    sample's to the discrete state). ``control`` is in the model's units
    (u, not the actuators' τ = S u). Nothing reads this output back into
    the loop, so its feedthrough makes no algebraic loop.

    Args:
        model: The :class:`~drake_deepmpc.models.ControlAffineModel` whose
            X (``state_lower``, ``state_upper``) and U (``input_lower``,
            ``input_upper``) are watched.
    """

    def __init__(self, model):
        super().__init__(model.time_step)
        self.model = model
        # The samples before the current one with x outside X and u outside U.
        self.declare_memory(counts=2)
        self._state_port = self.DeclareVectorInputPort("state", model.num_states)
        self._control_port = self.DeclareVectorInputPort("control", model.num_inputs)
        self.declare_step("constraint check", [self._state_port, self._control_port])
        self.declare_step_output(
            "constraint_diagnostics",
            len(ConstraintDiagnostics.get_fields()),
            lambda diagnostics: diagnostics,
        )

    def violations(self, x, u):
        """(state_violation, input_violation) of one sample (NaN for a
        non-finite x or u).

        Args:
            x: The sample's state x_t.
            u: The sample's input u_t, in the model's units.
        """
        x = np.asarray(x, dtype=float)
        state = self.model.state_violation(x) if all_finite(x) else np.nan
        return state, input_violation(self.model, u)

    def calc_step(self, context, memory):
        state, control = self.violations(
            self._state_port.Eval(context), self._control_port.Eval(context)
        )
        counts = memory.counts
        # In ConstraintDiagnostics' field order.
        return np.array(
            [
                state,
                control,
                counts[0] + _violated(state),
                counts[1] + _violated(control),
            ]
        )

    def update_memory(self, context, diagnostics, memory):
        """Keeps the sample's counts for the next sample.

        Args:
            context: This system's Context at the sample.
            diagnostics: The sample's step, a :data:`ConstraintDiagnostics`.
            memory: The groups to write.
        """
        memory.counts = diagnostics[2:]
