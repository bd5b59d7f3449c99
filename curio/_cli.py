"""Command-line plumbing shared by the scripts: a dataclass config becomes argparse.

Each script has one ``@dataclass`` config whose docstring's ``Attributes:``
section documents every field; :func:`parse_config` turns the fields into
``--flags`` (underscores become dashes) with that text as their help.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import types
import typing
from collections.abc import Sequence

__all__ = ["field_docs", "parse_config"]


def field_docs(cls: type) -> dict[str, str]:
    """The ``Attributes:`` entries of a class docstring, by field name.

    Examples:
        >>> @dataclasses.dataclass
        ... class C:
        ...     '''A config.
        ...
        ...     Attributes:
        ...         n: how many.
        ...     '''
        ...     n: int = 1
        >>> field_docs(C)
        {'n': 'how many.'}
    """
    docs: dict[str, str] = {}
    for base in reversed(cls.__mro__):
        docs.update(_own_field_docs(base))
    return docs


def _own_field_docs(cls: type) -> dict[str, str]:
    doc = cls.__dict__.get("__doc__") or ""
    docs: dict[str, str] = {}
    section = re.split(r"\n\s*Attributes:\s*\n", doc, maxsplit=1)
    if len(section) < 2:
        return docs
    current = None
    for line in section[1].splitlines():
        match = re.match(r"^\s{4,8}(\w+):\s*(.*)$", line)
        if match:
            current = match.group(1)
            docs[current] = match.group(2).strip()
        elif current and line.strip():
            docs[current] += " " + line.strip()
        elif not line.strip() and current:
            continue
    return docs


def _inner(tp):
    """``X`` of ``X | None`` (other types unchanged)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if args else tp
    return tp


def parse_config(cls: type, argv: Sequence[str] | None = None, description: str | None = None):
    """Build an instance of the dataclass ``cls`` from command-line arguments."""
    docs = field_docs(cls)
    parser = argparse.ArgumentParser(description=description or (cls.__doc__ or "").split("\n")[0])
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        tp = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        help_text = f"{docs.get(f.name, '')} (default: {default})"
        origin = typing.get_origin(_inner(tp))
        if tp is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default, help=help_text)
        elif origin in (list, tuple, Sequence):
            elem = typing.get_args(_inner(tp))[0]
            parser.add_argument(flag, nargs="+", type=elem, default=default, help=help_text)
        else:
            parser.add_argument(flag, type=_inner(tp), default=default, help=help_text)
    ns = parser.parse_args(argv)
    values = {f.name: getattr(ns, f.name) for f in dataclasses.fields(cls)}
    for f in dataclasses.fields(cls):
        if typing.get_origin(_inner(hints[f.name])) is tuple and values[f.name] is not None:
            values[f.name] = tuple(values[f.name])
    return cls(**values)
