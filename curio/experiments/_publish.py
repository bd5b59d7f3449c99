"""What the experiment publishes holds finite numbers only: strict JSON and CSV, or a clear error.

A number that is NaN or infinite in a table, a curve or a statistic means that
something upstream went wrong; it is refused where it would be written, with
the file and the entry named, instead of reaching a reader as ``NaN`` (which
strict JSON does not allow) or as a silently blank cell. An entry that has no
value by its nature (the share of the pushes before the first push) is None,
written as ``null``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import numbers
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["check_finite", "finite_csv", "finite_json"]


def _where(path: tuple[Any, ...]) -> str:
    return "".join(f"[{p!r}]" for p in path) or "the value"


def check_finite(x: Any, what: str, _path: tuple[Any, ...] = ()) -> None:
    """Refuse (ValueError naming ``what`` and the entry) a non-finite number anywhere in ``x``.

    ``x`` may nest dicts, lists and tuples; None, strings and bools pass.

    Examples:
        >>> check_finite({"a": [1.0, None, 2]}, "table1.json")
        >>> check_finite({"a": [1.0, float("nan")]}, "table1.json")
        Traceback (most recent call last):
        ...
        ValueError: table1.json: ['a'][1] is nan, not a finite number (nothing non-finite is published)
    """
    if isinstance(x, bool) or x is None or isinstance(x, str):
        return
    if isinstance(x, numbers.Real):
        if not math.isfinite(float(x)):
            raise ValueError(f"{what}: {_where(_path)} is {float(x)}, not a finite number (nothing non-finite is published)")
        return
    if isinstance(x, Mapping):
        for k, v in x.items():
            check_finite(v, what, (*_path, k))
        return
    if isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            check_finite(v, what, (*_path, i))
        return
    raise TypeError(f"{what}: {_where(_path)} is a {type(x).__name__}, not a number, string, None, list or dict")


def finite_json(x: Any, what: str, *, indent: int | None = 1) -> str:
    """``x`` as strict JSON (``allow_nan=False``) after :func:`check_finite`.

    Examples:
        >>> finite_json({"ratio": 0.5, "undefined": None}, "statistics.json", indent=None)
        '{"ratio": 0.5, "undefined": null}'
    """
    check_finite(x, what)
    return json.dumps(x, indent=indent, allow_nan=False)


def finite_csv(rows: Iterable[Iterable[Any]], what: str) -> str:
    """Rows as CSV text after :func:`check_finite` of every cell (None is an empty cell).

    Examples:
        >>> finite_csv([["pushes", "mean"], [0, None], [25, 0.5]], "curves.csv")
        'pushes,mean\\n0,\\n25,0.5\\n'
    """
    rows = [list(r) for r in rows]
    check_finite(rows, what)
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()
