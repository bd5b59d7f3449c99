"""Command-line plumbing shared by the scripts: a dataclass config becomes argparse, or is read from a file.

Each script has one ``@dataclass`` config whose docstring's ``Attributes:``
section documents every field; :func:`parse_config` turns the fields into
``--flags`` (underscores become dashes) with that text as their help.

A config class may group its fields: a class attribute ``GROUPS`` (a dict of
group name to field names) makes ``--help`` one section per group, each flag
with the first sentence of its doc (or its entry in a class attribute ``HELP``),
and adds ``--config FILE``: the settings
read from a TOML, YAML or JSON file (:func:`read_config_file`, nested by
group or flat), which the flags given beside it override. The fields named in
``HIDDEN`` keep their flags but leave ``--help`` (a config file is their place).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import re
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import tomllib

from curio._checks import is_finite_number, is_int

__all__ = ["check_fields", "config_values", "field_docs", "given_fields", "parse_config", "read_config_file"]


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


def _groups(cls: type) -> dict[str, tuple[str, ...]] | None:
    """``cls.GROUPS`` with every field of ``cls`` in exactly one group (the ungrouped ones in ``"other"``)."""
    groups = getattr(cls, "GROUPS", None)
    if groups is None:
        return None
    grouped = {name for fields in groups.values() for name in fields}
    rest = tuple(f.name for f in dataclasses.fields(cls) if f.name not in grouped)
    return {**groups, **({"other": rest} if rest else {})}


def _brief(doc: str) -> str:
    """The first sentence of a field's doc: up to its first ". " or "; " outside parentheses (or all of it).

    Examples:
        >>> _brief("pushes in D_0 (4 to 10**6). Collected once.")
        'pushes in D_0 (4 to 10**6)'
    """
    depth = 0
    for i, ch in enumerate(doc):
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if depth == 0 and ch in ".;" and doc[i + 1 : i + 2] in (" ", ""):
            return doc[:i]
    return doc


def _metavar(tp: Any) -> str:
    return {int: "N", float: "X", str: "TEXT"}.get(tp, "VALUE")


class _CompactHelp(argparse.HelpFormatter):
    """Help of grouped configs: the help column at 32, a list's metavar as ``N...``."""

    def __init__(self, prog: str) -> None:
        super().__init__(prog, max_help_position=32)

    def _format_args(self, action: argparse.Action, default_metavar: str) -> str:
        if action.nargs == "+":
            return f"{self._metavar_formatter(action, default_metavar)(1)[0]}..."
        return super()._format_args(action, default_metavar)


def _parser(cls: type, description: str | None, suppress: bool) -> argparse.ArgumentParser:
    docs = field_docs(cls)
    groups = _groups(cls)
    hidden = set(getattr(cls, "HIDDEN", ()))
    epilog = None
    if groups is not None:
        epilog = ("[default] after each help. --config FILE: TOML, YAML or JSON, a section per group above (or "
                  "flat; a run's config.json is one); flags override it. "
                  + (f"Rarer settings (flags too): {', '.join('--' + h.replace('_', '-') for h in sorted(hidden))}. "
                     if hidden else "") + "Each is documented in the config class.")
    grouped = {} if groups is None else {"usage": "%(prog)s [--config FILE] [--out DIR] [options]",
                                         "formatter_class": _CompactHelp}
    parser = argparse.ArgumentParser(description=description or (cls.__doc__ or "").split("\n")[0], epilog=epilog,
                                     argument_default=argparse.SUPPRESS if suppress else None, allow_abbrev=False,
                                     **grouped)
    hints = typing.get_type_hints(cls)
    sections: dict[str, Any] = {}
    if groups is not None:
        parser.add_argument("--config", metavar="FILE", default=argparse.SUPPRESS if suppress else None,
                            help="settings from a TOML, YAML or JSON file")
        sections = {name: parser.add_argument_group(name.replace("_", " ")) for name in groups}
    where = {name: g for g, names in (groups or {}).items() for name in names}
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        tp = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        doc = docs.get(f.name, "")
        # argparse %-formats help strings: a literal "%" in a docstring must reach it as "%%"
        if groups is None:
            help_text = f"{doc} (default: {default})"
        else:  # one short line: the brief help and the default (none where it is None: the help says what unset does)
            shown = " ".join(map(str, default)) if isinstance(default, (tuple, list)) else default
            help_text = (getattr(cls, "HELP", {}).get(f.name) or _brief(doc)) + ("" if default is None else f" [{shown}]")
        help_text = help_text.replace("%", "%%")
        if f.name in hidden:
            help_text = argparse.SUPPRESS
        origin = typing.get_origin(_inner(tp))
        kw: dict[str, Any] = {} if suppress else {"default": default}
        if groups is not None and tp is not bool and "const" not in f.metadata:
            kw["metavar"] = _metavar(typing.get_args(_inner(tp))[0] if origin in (list, tuple, Sequence) else _inner(tp))
        target = sections.get(where.get(f.name), parser)
        if tp is bool:
            target.add_argument(flag, action=argparse.BooleanOptionalAction, help=help_text, **kw)
        elif "const" in f.metadata:  # a flag whose value is optional: ``--flag`` alone means ``const``
            target.add_argument(flag, nargs="?", const=f.metadata["const"], type=_strict(_inner(tp)),
                                metavar=f.metadata.get("metavar"), help=help_text, **kw)
        elif origin in (list, tuple, Sequence):
            elem = typing.get_args(_inner(tp))[0]
            target.add_argument(flag, nargs="+", type=_strict(elem), help=help_text, **kw)
        else:
            target.add_argument(flag, type=_strict(_inner(tp)), help=help_text, **kw)
    parser.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS if suppress else False,
                        help="show torchrl's and curio's INFO lines (quiet by default)")
    return parser


def read_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """The settings in a config file: TOML (``.toml``, :mod:`tomllib`), YAML (``.yaml``/``.yml``, PyYAML) or JSON.

    A curio run folder's ``config.json`` (``{"format": ..., "config": {...}}``) gives its ``config``.

    Raises:
        FileNotFoundError: no such file.
        ImportError: a YAML file without PyYAML (``pip install 'curio[yaml]'``).
        ValueError: another suffix, a file that does not parse, or one that does not hold a mapping.

    Examples:
        >>> read_config_file("settings.ini")
        Traceback (most recent call last):
        ...
        ValueError: --config must be a .toml, .yaml, .yml or .json file, got 'settings.ini'
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".yaml", ".yml", ".json"):
        raise ValueError(f"--config must be a .toml, .yaml, .yml or .json file, got {str(path)!r}")
    if not path.is_file():
        raise FileNotFoundError(f"--config {str(path)!r}: no such file")
    if suffix == ".toml":
        parse, errors = tomllib.loads, (tomllib.TOMLDecodeError,)
    elif suffix == ".json":
        parse, errors = json.loads, (json.JSONDecodeError,)
    else:
        try:
            import yaml
        except ImportError:
            raise ImportError("a YAML config needs PyYAML: pip install 'curio[yaml]' (or use a .toml file)") from None
        parse, errors = yaml.safe_load, (yaml.YAMLError,)
    try:
        data = parse(path.read_text(encoding="utf-8"))
    except (*errors, UnicodeDecodeError) as e:
        raise ValueError(f"--config {str(path)!r} does not parse as {suffix[1:].upper()}: {e}") from None
    if isinstance(data, dict) and isinstance(data.get("format"), str) and isinstance(data.get("config"), dict):
        data = data["config"]  # a run folder's description: its settings
    if not isinstance(data, dict):
        raise ValueError(f"--config {str(path)!r} must hold a mapping of settings, got {type(data).__name__}")
    return data


def config_values(cls: type, data: Mapping[str, Any], what: str = "--config") -> dict[str, Any]:
    """The fields of ``cls`` set by a config mapping: its sections (``cls.GROUPS``' names) and flat entries.

    A key that names a group and holds a mapping is that group's section (a group may be named like one of
    its fields: ``[scenario] scenario = "distractor"``). Lists become tuples where the field is a tuple. An
    unknown name, a section that is not a mapping, or a field set twice is refused by name.

    Examples:
        >>> @dataclasses.dataclass
        ... class C:
        ...     GROUPS = {"size": ("n",)}
        ...     n: int = 1
        ...     names: tuple[str, ...] = ()
        >>> config_values(C, {"size": {"n": 3}, "names": ["a"]})
        {'n': 3, 'names': ('a',)}
    """
    groups = _groups(cls) or {}
    fields = {f.name for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}

    def put(name: str, value: Any, where: str) -> None:
        if name not in fields:
            raise ValueError(f"{what}: {where}{name!r} is not a setting (settings: {sorted(fields)}"
                             + (f"; sections: {sorted(groups)}" if groups else "") + ")")
        if name in values:
            raise ValueError(f"{what}: {name!r} is set twice")
        if isinstance(value, list) and typing.get_origin(_inner(hints[name])) is tuple:
            value = tuple(value)
        values[name] = value

    for key, value in data.items():
        if key in groups and (key not in fields or isinstance(value, dict)):  # a section (a group may share a name)
            if not isinstance(value, dict):
                raise ValueError(f"{what}: the section {key!r} must be a table of settings, got {value!r}")
            for name, v in value.items():
                if name not in groups[key]:
                    raise ValueError(f"{what}: [{key}] {name!r} is not a setting of that section "
                                     f"(its settings: {list(groups[key])})")
                put(name, v, f"[{key}] ")
        else:
            put(key, value, "")
    return values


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
    """The fields of ``cls`` whose flags ``argv`` names, or its ``--config`` file sets (given, whatever their value).

    Examples:
        >>> @dataclasses.dataclass
        ... class C:
        ...     n: int = 1
        ...     m: int = 2
        >>> given_fields(C, ["--m", "2"])
        {'m'}
    """
    names = {f.name for f in dataclasses.fields(cls)}
    ns = vars(_parser(cls, None, suppress=True).parse_args(argv))
    from_file = set(config_values(cls, read_config_file(ns["config"]))) if ns.get("config") is not None else set()
    return (set(ns) | from_file) & names


def parse_config(cls: type, argv: Sequence[str] | None = None, description: str | None = None):
    """Build an instance of the dataclass ``cls`` from command-line arguments (and apply ``-v``: :func:`set_verbosity`).

    With ``cls.GROUPS``, ``--config FILE`` gives the values the flags do not (:func:`read_config_file`,
    :func:`config_values`); the class's defaults fill the rest.
    """
    hints = typing.get_type_hints(cls)
    ns = vars(_parser(cls, description, suppress=True).parse_args(argv))
    set_verbosity(ns.pop("verbose", False))
    path = ns.pop("config", None)
    values = config_values(cls, read_config_file(path)) if path is not None else {}
    for name, value in ns.items():
        if typing.get_origin(_inner(hints[name])) is tuple and value is not None:
            value = tuple(value)
        values[name] = value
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
