"""The ``state`` input every part of a controller reads, and the error for it
left unconnected."""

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


def eval_state(system, port, context):
    """x_t from ``system``'s ``port``, or :func:`unconnected_state_error`."""
    try:
        return port.Eval(context)
    except RuntimeError:
        # Checked only on failure: HasValue evaluates the port a second time.
        if port.HasValue(context):
            raise
        raise unconnected_state_error(system) from None
