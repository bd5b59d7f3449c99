"""The small type predicates that curio's argument and file checks share."""

from __future__ import annotations

import math
import numbers
from typing import Any

__all__ = ["is_int", "is_real", "is_finite_number"]


def is_int(v: Any) -> bool:
    """A Python int, not a bool.

    Examples:
        >>> is_int(3), is_int(True), is_int(3.0)
        (True, False, False)
    """
    return isinstance(v, int) and not isinstance(v, bool)


def is_real(v: Any) -> bool:
    """A real number (int, float or numpy scalar), not a bool (nor numpy's bool, which is no ``numbers.Real``).

    Examples:
        >>> import numpy as np
        >>> is_real(2.5), is_real(np.float32(1)), is_real(True), is_real(np.True_), is_real("1")
        (True, True, False, False, False)
    """
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def is_finite_number(v: Any) -> bool:
    """A finite Python int or float, not a bool (what JSON holds as a number).

    Examples:
        >>> is_finite_number(1), is_finite_number(float("nan")), is_finite_number(False)
        (True, False, False)
    """
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
