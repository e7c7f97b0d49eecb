"""The ``state`` input every part of a controller reads, and the error for it
left unconnected."""

def unconnected_state_error(system):
    """The RuntimeError for ``system``'s unconnected ``state`` input, naming
    the controller that exports it (Drake's own error names only the inner
    port).

    Args:
        system: The system whose ``state`` input is unconnected.

    Returns:
        The `RuntimeError` to raise.
    """
    path = system.GetSystemPathname()
    controller = path.rpartition("::")[0]
    where = f"the controller {controller}" if controller else path
    return RuntimeError(
        f"the input port 'state' of {where} is not connected (the measured "
        "x_t; the reference governor reads x_0 from it at initialization): "
        "connect the plant's state output to it"
    )


def eval_state(system, port, context):
    """x_t from ``system``'s ``port``, or :func:`unconnected_state_error`.

    Args:
        system: The system that owns ``port``.
        port: Its ``state`` input port.
        context: The system's Context.

    Returns:
        x_t, the port's value.

    Raises:
        RuntimeError: ``port`` is unconnected (:func:`unconnected_state_error`),
            or Drake's own error from evaluating a connected one.
    """
    try:
        return port.Eval(context)
    except RuntimeError:
        # Checked only on failure: HasValue evaluates the port a second time.
        if port.HasValue(context):
            raise
        raise unconnected_state_error(system) from None
