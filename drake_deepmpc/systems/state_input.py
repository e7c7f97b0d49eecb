"""The ``state`` input every part of a controller reads, the error for it
left unconnected, and the finiteness check of what it carries."""

import math

import numpy as np


def unconnected_state_error(system):
    """The RuntimeError for ``system``'s unconnected ``state`` input, naming
    the controller that exports it (Drake's own error names only the inner
    port)."""
    path = system.GetSystemPathname()
    controller = path.rpartition("::")[0]
    where = f"the controller {controller}" if controller else path
    return RuntimeError(
        f"the input port 'state' of {where} is not connected (the measured "
        "x_t; the reference governor reads x_0 from it at initialization): "
        "connect the plant's state output to it"
    )


def all_finite(values):
    """Whether every entry of the float array ``values`` is finite: a finite
    sum proves it at half the cost of ``np.isfinite`` on a sample's small
    vectors; only a sum that overflows is checked entry by entry."""
    return math.isfinite(values.sum()) or bool(np.isfinite(values).all())


def eval_state(system, port, context):
    """x_t from ``system``'s ``port``, or :func:`unconnected_state_error`."""
    if not port.HasValue(context):
        raise unconnected_state_error(system)
    return port.Eval(context)
