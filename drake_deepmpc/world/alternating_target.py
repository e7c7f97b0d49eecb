"""A set-point schedule for the ``target`` input: the soak run's re-plans."""

from pydrake.systems.framework import LeafSystem


class AlternatingTarget(LeafSystem):
    """Outputs x^s, then x^s + ``offset``, switching every ``period`` samples.

    .. pydrake_system::

        name: AlternatingTarget
        output_ports:
        - target

    Connect ``target`` to a controller's ``target`` input.

    Args:
        model: The model whose set-point x^s (``state_setpoint``) and sample
            time Ts the schedule uses.
        offset: The change of set-point, one entry per state.
        period: The samples between two switches.
    """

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
