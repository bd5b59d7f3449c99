"""Command-line plumbing shared by the scripts: a dataclass config becomes argparse.

Each script has one ``@dataclass`` config whose docstring's ``Attributes:``
section documents every field; :func:`parse_config` turns the fields into
``--flags`` (underscores become dashes) with that text as their help.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import re
import types
import typing
from collections.abc import Sequence

from curio._checks import is_finite_number, is_int

__all__ = ["field_docs", "parse_config", "given_fields", "check_fields"]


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


def _parser(cls: type, description: str | None, suppress: bool) -> argparse.ArgumentParser:
    docs = field_docs(cls)
    parser = argparse.ArgumentParser(description=description or (cls.__doc__ or "").split("\n")[0],
                                     argument_default=argparse.SUPPRESS if suppress else None, allow_abbrev=False)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        tp = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        # argparse %-formats help strings: a literal "%" in a docstring must reach it as "%%"
        help_text = f"{docs.get(f.name, '')} (default: {default})".replace("%", "%%")
        origin = typing.get_origin(_inner(tp))
        kw = {} if suppress else {"default": default}
        if tp is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, help=help_text, **kw)
        elif "const" in f.metadata:  # a flag whose value is optional: ``--flag`` alone means ``const``
            parser.add_argument(flag, nargs="?", const=f.metadata["const"], type=_strict(_inner(tp)),
                                metavar=f.metadata.get("metavar"), help=help_text, **kw)
        elif origin in (list, tuple, Sequence):
            elem = typing.get_args(_inner(tp))[0]
            parser.add_argument(flag, nargs="+", type=_strict(elem), help=help_text, **kw)
        else:
            parser.add_argument(flag, type=_strict(_inner(tp)), help=help_text, **kw)
    parser.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS if suppress else False,
                        help="show the libraries' INFO lines (torchrl's, curio's); quiet by default")
    return parser


def set_verbosity(verbose: bool) -> None:
    """Scripts only: quiet by default (progress bars and results), the libraries' INFO lines with ``-v``.

    Sets the ``torchrl`` logger's level (WARNING, or INFO with ``verbose``) and
    ``RL_LOGGING_LEVEL`` for the worker processes the script starts (they
    import torchrl afresh); with ``verbose`` curio's own logger (a
    ``NullHandler`` otherwise) also prints its INFO lines to stderr.
    """
    level = logging.INFO if verbose else logging.WARNING
    logging.getLogger("torchrl").setLevel(level)
    os.environ["RL_LOGGING_LEVEL"] = logging.getLevelName(level)
    log = logging.getLogger("curio")
    if verbose and not any(getattr(h, "_curio_cli", False) for h in log.handlers):
        handler = logging.StreamHandler()
        handler._curio_cli = True  # type: ignore[attr-defined]
        handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)


def _strict(tp):
    """argparse's converter for ``tp``: ``int`` refuses "1.5" and "nan"-like text, ``float`` refuses nan/inf."""
    if tp is float:
        def to_float(text: str) -> float:
            value = float(text)
            if value != value or value in (float("inf"), float("-inf")):
                raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
            return value

        to_float.__name__ = "float"
        return to_float
    return tp


def given_fields(cls: type, argv: Sequence[str] | None) -> set[str]:
    """The fields of ``cls`` whose flags ``argv`` names (given explicitly, whatever their value).

    Examples:
        >>> @dataclasses.dataclass
        ... class C:
        ...     n: int = 1
        ...     m: int = 2
        >>> given_fields(C, ["--m", "2"])
        {'m'}
    """
    names = {f.name for f in dataclasses.fields(cls)}
    return set(vars(_parser(cls, None, suppress=True).parse_args(argv))) & names


def parse_config(cls: type, argv: Sequence[str] | None = None, description: str | None = None):
    """Build an instance of the dataclass ``cls`` from command-line arguments (and apply ``-v``: :func:`set_verbosity`)."""
    hints = typing.get_type_hints(cls)
    ns = _parser(cls, description, suppress=False).parse_args(argv)
    set_verbosity(ns.verbose)
    values = {f.name: getattr(ns, f.name) for f in dataclasses.fields(cls)}
    for f in dataclasses.fields(cls):
        if typing.get_origin(_inner(hints[f.name])) is tuple and values[f.name] is not None:
            values[f.name] = tuple(values[f.name])
    return cls(**values)


def check_fields(config: object, rules: dict[str, str]) -> None:
    """Check fields of a script config by short rules; the error names the flag and what it accepts.

    Rules: ``"int>=N"``, ``"int>=N<=M"``, ``"num>0"``, ``"num>=0"``, ``"frac"`` (in (0, 1]), ``"bool"``, ``"str"``,
    ``"choice:a|b"``, ``"ray"`` (a Ray address: ``local``, ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``);
    a leading ``"?"`` also accepts None.

    Examples:
        >>> @dataclasses.dataclass
        ... class C:
        ...     n: int = 0
        >>> check_fields(C(), {"n": "int>=1"})
        Traceback (most recent call last):
        ...
        ValueError: --n must be an int >= 1, got 0
    """
    for name, rule in rules.items():
        value = getattr(config, name)
        flag = "--" + name.replace("_", "-")
        if rule.startswith("?"):
            if value is None:
                continue
            rule = rule[1:]
        number = is_finite_number(value)
        if rule.startswith("int>="):
            low, _, high = rule[5:].partition("<=")
            low, high = int(low), (int(high) if high else None)
            ok = is_int(value) and value >= low and (high is None or value <= high)
            what = f"an int >= {low}" + (f" and <= {high}" if high is not None else "")
        elif rule == "num>0":
            ok, what = number and value > 0, "a finite number > 0"
        elif rule == "num>=0":
            ok, what = number and value >= 0, "a finite number >= 0"
        elif rule == "frac":
            ok, what = number and 0 < value <= 1, "a number in (0, 1]"
        elif rule == "bool":
            ok, what = isinstance(value, bool), "a bool"
        elif rule == "str":
            ok, what = isinstance(value, str) and bool(value), "a non-empty string"
        elif rule == "ray":
            ok = isinstance(value, str) and (value in ("local", "auto")
                                             or re.fullmatch(r"(ray://)?[\w.\-\[\]:]+:\d{1,5}", value) is not None)
            what = "'local' (start a local Ray), 'auto', 'HOST:PORT' or 'ray://HOST:PORT'"
        elif rule.startswith("choice:"):
            choices = rule[7:].split("|")
            ok, what = value in choices, f"one of {choices}"
        else:
            raise ValueError(f"unknown rule {rule!r}")
        if not ok:
            raise ValueError(f"{flag} must be {what}{' (or unset)' if rules[name].startswith('?') else ''}, got {value!r}")
