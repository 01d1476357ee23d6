"""Errors that rsobench reports to users.

Every error raised for bad input names the field, the value and what is allowed, so
that the command line can print it as one line without a traceback.
"""

from __future__ import annotations


class RsobenchError(Exception):
    """Base class of every error rsobench reports to a user as one line."""


class SpecError(RsobenchError, ValueError):
    """A dataset spec (or another user input) holds a value that is not allowed.

    Parameters
    ----------
    field : str
        Dotted name of the field, e.g. ``"orbit.tle[1]"``.
    value : object
        The value that was given.
    allowed : str
        What is allowed instead, in words.
    """

    def __init__(self, field: str, value: object, allowed: str):
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r}: {allowed}")


class GeometryError(RsobenchError):
    """The orbit, observer and time give no usable observation (e.g. never visible)."""


class DatasetError(RsobenchError):
    """A dataset folder is missing, inconsistent, or belongs to another spec."""


def require(ok: bool, field: str, value: object, allowed: str) -> None:
    """Raise :class:`SpecError` naming ``field``, ``value`` and what is ``allowed`` unless ``ok``."""
    if not ok:
        raise SpecError(field, value, allowed)


def check_number(field: str, value: object, low: float | None = None, high: float | None = None,
                 integer: bool = False, unit: str = "") -> float | int:
    """A finite number in ``[low, high]`` (an integer where asked), else :class:`SpecError`.

    Booleans are not numbers here. Returns the value as ``int`` or ``float``.
    """
    import math
    import numbers

    kind = "an integer" if integer else "a finite number"
    bounds = (f" from {low:g} to {high:g}" if low is not None and high is not None
              else f" >= {low:g}" if low is not None else f" <= {high:g}" if high is not None else "")
    allowed = f"{kind}{f' ({unit})' if unit else ''}{bounds}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SpecError(field, value, allowed)
    number = float(value)
    if (not math.isfinite(number) or (integer and number != int(number))
            or (low is not None and number < low) or (high is not None and number > high)):
        raise SpecError(field, value, allowed)
    return int(number) if integer else number
