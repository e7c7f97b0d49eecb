"""The ValueError of a config field out of its allowed range."""


def require(ok, name, value, allowed):
    """ValueError naming the field, its value and the allowed range unless ``ok``."""
    if not ok:
        raise ValueError(f"{name}={value!r} is invalid; allowed: {allowed}")


def require_length(name, value, length):
    """ValueError unless ``value`` is a list of ``length`` numbers."""
    require(len(value) == length, name, list(value), f"a list of {length} numbers")
