"""A piecewise-constant set-point schedule for a controller's ``target``
input: x^s until the first change, then each scheduled set-point from its
time on."""

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import LeafSystem

#: A change scheduled at t_c takes effect at the first sample t_k >= t_c
#: − this (relative to t_c): t_k accumulated in floating point may fall a
#: hair below the t_c it is meant to equal.
_TIME_TOLERANCE = 1e-9


@dataclass
class TargetChange:
    """One entry of a set-point schedule: from ``time`` [s] on, the
    controller's ``target`` is ``setpoint`` (a new x^s, n numbers). In YAML,
    ``targets: [{time: 2.0, setpoint: [...]}, ...]``."""

    time: float = 0.0
    setpoint: list[float] = field(default_factory=list)


class SetpointSchedule(LeafSystem):
    """Outputs the set-point in force: ``initial`` until the first change,
    then the set-point of the last change whose time has come.

    .. pydrake_system::

        name: SetpointSchedule
        output_ports:
        - target

    ``target`` depends on the time alone (no state, no input), so a
    controller's governor reads a change at the first sample t_k at or after
    its time and re-plans from there (see
    :class:`~drake_deepmpc.systems.reference_governor.ReferenceGovernor`);
    the governor, not this system, refuses a set-point it cannot hold.

    Args:
        initial: The set-point from t = 0 (n numbers), usually the model's
            ``state_setpoint``.
        changes: (time [s], set-point) pairs or :class:`TargetChange` entries,
            times finite, >= 0 and strictly increasing, each set-point n
            numbers.

    Raises:
        ValueError: naming ``targets`` and the entry, for a time or a
            set-point outside what is allowed.
    """

    def __init__(self, initial, changes):
        super().__init__()
        initial = np.asarray(initial, dtype=float)
        self.times, setpoints = checked_changes(changes, initial.size)
        self.setpoints = np.vstack([initial, setpoints])
        self.DeclareVectorOutputPort(
            "target",
            initial.size,
            self._calc,
            prerequisites_of_calc={self.time_ticket()},
        )

    def setpoint_at(self, time):
        """The set-point in force at ``time`` [s].

        Args:
            time: The time [s].
        """
        reached = self.times - _TIME_TOLERANCE * np.maximum(1.0, self.times) <= time
        return self.setpoints[np.count_nonzero(reached)]

    def _calc(self, context, output):
        output.SetFromVector(self.setpoint_at(context.get_time()))


def checked_changes(changes, num_states):
    """The times (k,) and set-points (k, n) of a schedule's ``changes``
    ((time, set-point) pairs or :class:`TargetChange` entries).

    Args:
        changes: (time, set-point) pairs or :class:`TargetChange` entries, in
            increasing time.
        num_states: n.

    Raises:
        ValueError: naming ``targets[k]`` for an entry that is no pair, a
            time that is not finite, negative or not after the previous
            entry's, or a set-point of other than ``num_states`` numbers.
    """
    times, setpoints = [], []
    for k, change in enumerate(changes):
        pair = (
            (change.time, change.setpoint)
            if isinstance(change, TargetChange)
            else tuple(change)
        )
        if len(pair) != 2:
            raise ValueError(
                f"targets[{k}]={change!r} is invalid; allowed: a (time, set-point) pair"
            )
        time, setpoint = float(pair[0]), np.asarray(pair[1], dtype=float)
        if not np.isfinite(time) or time < 0 or (times and time <= times[-1]):
            after = f", after targets[{k - 1}].time={times[-1]!r}" if times else ""
            raise ValueError(
                f"targets[{k}].time={time!r} is invalid; allowed: a finite time "
                f">= 0 [s]{after}"
            )
        if setpoint.shape != (num_states,):
            raise ValueError(
                f"targets[{k}].setpoint={setpoint.tolist()} is invalid; allowed: "
                f"a list of {num_states} numbers (the state's size)"
            )
        times.append(time)
        setpoints.append(setpoint)
    return np.array(times), np.array(setpoints).reshape(len(times), num_states)
