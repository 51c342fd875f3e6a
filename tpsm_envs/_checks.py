"""Small argument checks shared by the supervisor and the robot models."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from tpsm_envs.errors import ConfigurationError

__all__ = ["as_flag", "damping_levels", "is_number", "nonnegative", "positive", "real_array", "shown"]


def _plain(value: object) -> object:
    """NumPy scalars and arrays as Python numbers and lists, also inside tuples and lists."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    if isinstance(value, (tuple, list)):
        return type(value)(_plain(v) for v in value)
    return value


def shown(value: object) -> str:
    """``repr`` of a value in an error message, with NumPy values as plain Python."""
    return repr(_plain(value))


def is_number(value: Any) -> bool:
    """A real scalar: a Python or NumPy number or a 0-d numeric array, not a bool or a string."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or np.ndim(value) != 0:
        return False
    return np.issubdtype(np.asarray(value).dtype, np.number) and np.isrealobj(value)


def _has_bool(value: object) -> bool:
    """A bool anywhere in nested lists and tuples, also a boolean NumPy array among them."""
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, np.ndarray) and value.dtype.kind == "b"):
        return True
    return isinstance(value, (list, tuple)) and any(_has_bool(v) for v in value)


def real_array(value: object) -> NDArray[np.float64] | None:
    """``value`` as a float array if it holds real numbers only, else None.

    A number, or nested lists, tuples and arrays of them; not bools (also one in a
    list of numbers, which NumPy would read as 1.0 or 0.0), strings, complex
    numbers, None or other objects.
    """
    if isinstance(value, (str, bytes)) or _has_bool(value):
        return None
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):  # ragged
        return None
    if raw.dtype.kind not in "iuf":
        return None
    return raw.astype(float)


def as_flag(name: str, value: object) -> bool:
    """``value`` as a bool: True, False, NumPy booleans, or the integers 0 and 1."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ConfigurationError(name, f"must be True or False, got {value!r}")


def integer_at_least(name: str, value: object, minimum: int, unit: str = "") -> int:
    """``value`` as an int; ConfigurationError(name) unless it is an integer (not a bool) >= ``minimum``.

    ``unit`` is shown in the message, e.g. ``"pixel"``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        shown_unit = f" [{unit}]" if unit else ""
        raise ConfigurationError(name, f"must be an integer >= {minimum}{shown_unit}, got {value!r}")
    return int(value)


def positive(name: str, value: Any) -> float:
    """``value`` as a float; ConfigurationError(name) unless it is a finite number > 0."""
    if not (is_number(value) and np.isfinite(value) and value > 0):
        raise ConfigurationError(name, f"must be a finite number > 0, got {shown(value)}")
    return float(value)


def nonnegative(name: str, value: Any) -> float:
    """``value`` as a float; ConfigurationError(name) unless it is a finite number >= 0."""
    if not (is_number(value) and np.isfinite(value) and value >= 0):
        raise ConfigurationError(name, f"must be a finite number >= 0, got {shown(value)}")
    return float(value)


def amplitude_ceiling(value: Any) -> float:
    """``max_amplitude`` (``SupervisorConfig``, ``SupervisorParams``) as a float: a finite number >= 1.

    Raises:
        ConfigurationError: ``max_amplitude``: not a finite number >= 1 (multiples of u1+).
    """
    if not (is_number(value) and np.isfinite(value) and value >= 1):
        raise ConfigurationError(
            "max_amplitude", f"must be a finite number >= 1 (multiples of u1+), got {shown(value)}"
        )
    return float(value)


def damping_levels(value: object) -> NDArray[np.float64]:
    """The damping lambda of eq. (14) as a flat array of one or more numbers >= 0.

    Raises:
        ConfigurationError: ``damping``: not a number or a flat sequence of numbers, or one < 0.
    """
    lams = real_array(value)
    if lams is None or np.ndim(lams) > 1 or np.size(lams) == 0:
        raise ConfigurationError("damping", f"must be a number or a flat sequence of numbers, got {shown(value)}")
    lams = np.atleast_1d(lams)
    for lam in lams:
        nonnegative("damping", lam)
    return lams
