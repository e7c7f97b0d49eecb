"""The ValueError of a config field out of its allowed range, and boxes
in words for the messages."""


def require(ok, name, value, allowed):
    """ValueError naming the field, its value and the allowed range unless ``ok``."""
    if not ok:
        raise ValueError(f"{name}={value!r} is invalid; allowed: {allowed}")


def require_length(name, value, length):
    """ValueError unless ``value`` is a list of ``length`` numbers."""
    require(len(value) == length, name, list(value), f"a list of {length} numbers")


def box_text(lower, upper):
    """A box in words, its ranges per component: "[-2.5, 2.5] × [1.5, 18.5]"."""
    return " × ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in zip(lower, upper))
