"""A sensor that drops out: NaN measurements at chosen samples."""

import numpy as np
from pydrake.systems.framework import LeafSystem


class FaultySensor(LeafSystem):
    """Passes the state through, but NaN every ``period`` samples (none if
    None) and at the samples in ``steps``.

    .. pydrake_system::

        name: FaultySensor
        input_ports:
        - state
        output_ports:
        - measured_state

    ``measured_state`` is direct feedthrough of ``state``.

    Args:
        model: The model whose state is measured (its ``num_states`` and
            ``time_step`` Ts).
        period: A sample count: every ``period``-th sample (from sample 1)
            reads NaN; None: no periodic fault.
        steps: Further sample indices k (t = k Ts) that read NaN.
    """

    def __init__(self, model, period=None, steps=()):
        super().__init__()
        self._time_step, self._period = model.time_step, period
        self._steps = frozenset(steps)
        n = model.num_states
        self._input = self.DeclareVectorInputPort("state", n)
        self.DeclareVectorOutputPort(
            "measured_state",
            n,
            self._calc,
            prerequisites_of_calc={self._input.ticket(), self.time_ticket()},
        )

    def _calc(self, context, output):
        step = int(round(context.get_time() / self._time_step))
        periodic = self._period is not None and step > 0 and step % self._period == 0
        faulty = periodic or step in self._steps
        value = self._input.Eval(context)
        output.SetFromVector(np.full(value.size, np.nan) if faulty else value)
