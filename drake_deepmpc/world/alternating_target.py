"""A set-point schedule for the ``target`` input: the soak run's re-plans."""

from pydrake.systems.framework import LeafSystem


class AlternatingTarget(LeafSystem):
    """Outputs x^s, then x^s + ``offset``, switching every ``period`` samples."""

    def __init__(self, model, offset, period):
        super().__init__()
        self._targets = (model.state_setpoint, model.state_setpoint + offset)
        self._period = period * model.time_step
        self.DeclareVectorOutputPort(
            "target",
            model.num_states,
            self._calc,
            prerequisites_of_calc={self.time_ticket()},
        )

    def _calc(self, context, output):
        index = int(context.get_time() / self._period + 1e-9) % 2
        output.SetFromVector(self._targets[index])
