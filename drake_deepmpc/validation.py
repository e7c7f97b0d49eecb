"""The ValueError of a config field out of its allowed range, and boxes
in words for the messages."""


def require(ok, name, value, allowed):
    """ValueError naming the field, its value and the allowed range unless ``ok``.

    Args:
        ok: Whether the value is allowed.
        name: The field's name, e.g. "mpc.horizon".
        value: Its value.
        allowed: The allowed range in words.

    Raises:
        ValueError: unless ``ok``.
    """
    if not ok:
        raise ValueError(f"{name}={value!r} is invalid; allowed: {allowed}")


def require_one_of(name, value, choices):
    """ValueError naming the field unless ``value`` is one of ``choices``.

    Args:
        name: The field's name, e.g. "learning.labels".
        value: Its value.
        choices: The allowed values.

    Raises:
        ValueError: unless ``value`` is in ``choices``.
    """
    require(value in choices, name, value, f"one of {choices}")


def require_length(name, value, length):
    """ValueError unless ``value`` is a list of ``length`` numbers.

    Args:
        name: The field's name.
        value: Its value, a sequence.
        length: The required length.

    Raises:
        ValueError: unless ``value`` has ``length`` entries.
    """
    require(len(value) == length, name, list(value), f"a list of {length} numbers")


def box_text(lower, upper):
    """A box in words, its ranges per component: "[-2.5, 2.5] × [1.5, 18.5]".

    Args:
        lower: The lower bounds.
        upper: The upper bounds.
    """
    return " × ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in zip(lower, upper))
