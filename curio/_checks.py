"""The small type predicates that curio's argument and file checks share."""

from __future__ import annotations

import math
import numbers
from typing import Any

__all__ = ["is_int", "is_real", "is_finite_number", "first_non_finite"]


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


def first_non_finite(obj: Any, max_depth: int = 200) -> tuple[str, Any] | None:
    """Where ``obj`` (nested dicts, lists and tuples of numbers) holds a NaN or infinity first, as ``(place, value)``; None if nowhere.

    The numbers looked at are Python floats, numpy floating scalars and the
    elements of floating tensors and numpy arrays (a tensor is reported by its
    place, with its first bad element). The place reads like a subscript:
    ``"['active']['avg_sse']"``, ``"[2]"`` (``""`` for ``obj`` itself). Nesting
    deeper than ``max_depth`` is reported as ``(place, "too deep")``.

    Examples:
        >>> first_non_finite({"a": [1.0, 2]}) is None
        True
        >>> first_non_finite({"a": [1.0, float("inf")]})
        ("['a'][1]", inf)
    """
    stack: list[tuple[str, Any, int]] = [("", obj, 0)]
    while stack:
        place, x, depth = stack.pop()
        if isinstance(x, float):
            if not math.isfinite(x):
                return place, x
            continue
        if hasattr(x, "dtype") and hasattr(x, "ndim"):  # a tensor, a numpy array or scalar
            bad = _first_bad_element(x) if _is_float_dtype(x) else None
            if bad is not None:
                return place, bad
            continue
        if isinstance(x, (dict, list, tuple)):
            if depth >= max_depth:
                return place, "too deep"
            items = x.items() if isinstance(x, dict) else enumerate(x)
            for k, v in reversed(list(items)):
                stack.append((f"{place}[{k!r}]", v, depth + 1))
    return None


def _is_float_dtype(x: Any) -> bool:
    dt = x.dtype
    if hasattr(dt, "is_floating_point"):  # torch
        return bool(dt.is_floating_point or dt.is_complex)
    return getattr(dt, "kind", "") in ("f", "c")  # numpy


def _first_bad_element(x: Any) -> float | None:
    import numpy as np

    if hasattr(x, "detach"):  # a torch tensor
        t = x.detach()
        mask = ~t.isfinite()
        return float(t[mask].reshape(-1)[0].real if t.is_complex() else t[mask].reshape(-1)[0]) if bool(mask.any()) else None
    a = np.asarray(x)
    mask = ~np.isfinite(a)
    return float(np.real(a[mask].reshape(-1)[0])) if bool(mask.any()) else None
