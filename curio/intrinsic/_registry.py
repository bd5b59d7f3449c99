"""Interest models by name: specs a user writes, one registry that builds them.

A *spec* names a registered interest model and, in brackets, the options it
changes from their defaults::

    iac
    iac(split=errors, floor=0.01, pick=spread, histories=own)
    uniform(partition=iac)

Names and option keys are lower-case words (``[a-z][a-z0-9_]*``); a value is a
word (``own``, ``true``, ``none``) or a number (``0.01``, ``1e-3``). The parser
is strict and runs no code: an unknown name, option or value is refused with a
message naming it and what is accepted. :func:`canonical_spec` writes a spec
in one form (the model's name, then the options that differ from its
defaults, sorted by key), so that two ways of writing the same model give the
same key: ``iac(pick=spread, floor=0.01)`` and ``iac(floor=0.01,pick=spread)``
are both ``iac(floor=0.01, pick=spread)``, and ``iac(pick=random)`` is ``iac``.

The registry holds each name's builder, its options with their defaults, a
one-line description and tags (families such as ``"iac"`` are read from the
tags). :func:`register` adds a model from any module, the way the models
below are added; :func:`register_preset` gives a spec a short name (a preset
is read as its spec, and options written after it override the spec's).
:func:`interest_from_spec` returns what :class:`~curio.intrinsic.RegionLearner`
takes as its ``interest``: a factory it calls with the command space's box and
its options.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from curio.intrinsic._iac import IAC, IACOptions
from curio.intrinsic._interest import RIAC, ErrorMaxInterest, OracleInterest, UniformInterest

__all__ = ["InterestEntry", "InterestSpec", "Option", "canonical_spec", "describe_registry", "interest_entry",
           "interest_from_spec", "parse_spec", "register", "register_preset", "registered_names", "resolve_spec",
           "unregister"]

Value = str | float | int | bool | None

_WORD = re.compile(r"[a-z][a-z0-9_]*\Z")
_TOKEN = re.compile(r"\s*(?:(?P<word>[A-Za-z_][A-Za-z0-9_.+-]*)|(?P<number>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
                    r"|(?P<punct>[(),=]))")


@dataclass(frozen=True)
class Option:
    """One option of a registered model: its default and the values it accepts.

    Attributes:
        default: the value the model takes when a spec does not set it.
        words: the word values accepted (``None`` is written ``none``, booleans ``true`` / ``false``).
        number: the closed range ``(low, high)`` of the numbers accepted, or None for no number.
        doc: what the option does, in a few words.

    Examples:
        >>> Option("inherit", words=("inherit", "own")).accepts("own")
        True
        >>> Option(None, words=(None,), number=(0.0, 1.0)).accepts(2.0)
        False
    """

    default: Value
    words: tuple[Value, ...] = ()
    number: tuple[float, float] | None = None
    doc: str = ""

    def accepts(self, value: Value) -> bool:
        """Whether ``value`` (as parsed from a spec) is one this option takes."""
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return self.number is not None and math.isfinite(value) and self.number[0] <= value <= self.number[1]
        return value in self.words and any(type(value) is type(w) for w in self.words if w == value)

    def describe(self) -> str:
        """``word|word|a number in [low, high]``."""
        shown = [_format(w) for w in self.words]
        if self.number is not None:
            shown.append(f"a number in [{_format(self.number[0])}, {_format(self.number[1])}]")
        return "|".join(shown)


@dataclass(frozen=True)
class InterestEntry:
    """A registered interest model.

    Attributes:
        name: its spec name.
        build: ``build(options, context) -> interest``: a :class:`~curio.intrinsic.RegionLearner`
            ``interest`` (a factory called as :class:`~curio.intrinsic.IAC` is, or None for IAC) from
            the full options (every key, defaults filled in) and the caller's context (e.g. ``worth``
            for the oracle); it raises ``ValueError`` on options that do not go together.
        options: its options by key.
        description: one line saying what it is.
        tags: the families it belongs to (e.g. ``"iac"``, ``"regions"``, ``"baseline"``).
    """

    name: str
    build: Callable[[dict[str, Value], Mapping[str, Any]], Any]
    options: Mapping[str, Option]
    description: str
    tags: frozenset[str] = field(default_factory=frozenset)


@dataclass(frozen=True)
class InterestSpec:
    """A parsed spec: a name and the options it sets, in the order written.

    ``str()`` writes it back in the spec syntax (the canonical form once
    :func:`resolve_spec` has dropped the defaults and sorted the keys).
    """

    name: str
    options: tuple[tuple[str, Value], ...] = ()

    def __str__(self) -> str:
        if not self.options:
            return self.name
        return f"{self.name}({', '.join(f'{k}={_format(v)}' for k, v in self.options)})"


_ENTRIES: dict[str, InterestEntry] = {}
_PRESETS: dict[str, tuple[InterestSpec, str]] = {}


def _format(value: Value) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def _value(token: str, is_number: bool) -> Value:
    if is_number:
        number = float(token)
        return int(token) if re.fullmatch(r"[-+]?\d+", token) else number
    return {"none": None, "true": True, "false": False}.get(token, token)


def parse_spec(text: str) -> InterestSpec:
    """Parses ``name`` or ``name(key=value, ...)`` (no look-up in the registry: see :func:`resolve_spec`).

    Raises:
        ValueError: ``text`` is not a string in the spec syntax, or sets an option twice; the
            message quotes the spec and says what was expected where.

    Examples:
        >>> parse_spec("iac(split=errors, floor=0.01)")
        InterestSpec(name='iac', options=(('split', 'errors'), ('floor', 0.01)))
        >>> parse_spec("iac(floor=)")
        Traceback (most recent call last):
        ...
        ValueError: spec 'iac(floor=)': expected a value (a word or a number) after 'floor=', got ')'
    """
    if not isinstance(text, str):
        raise ValueError(f"a spec must be a string like 'iac' or 'iac(floor=0.01)', got {type(text).__name__}")
    tokens: list[tuple[str, str]] = []
    pos, src = 0, text.strip()
    while pos < len(src):
        m = _TOKEN.match(src, pos)
        if m is None or m.end() == pos:
            raise ValueError(f"spec {text!r}: unexpected character {src[pos]!r} at position {pos} (a spec is "
                             "name or name(key=value, ...))")
        kind = m.lastgroup
        tokens.append((kind, m.group(kind)))
        pos = m.end()
        while pos < len(src) and src[pos].isspace():
            pos += 1
    if not tokens or tokens[0][0] != "word" or not _WORD.match(tokens[0][1]):
        raise ValueError(f"spec {text!r}: must start with a model's name, a lower-case word like 'iac'")
    name, rest = tokens[0][1], tokens[1:]
    if not rest:
        return InterestSpec(name)

    def want(i: int, what: str, after: str) -> tuple[str, str]:
        if i >= len(rest):
            raise ValueError(f"spec {text!r}: expected {what} after {after!r}, got the end of the spec")
        return rest[i]

    if rest[0] != ("punct", "("):
        raise ValueError(f"spec {text!r}: expected '(' after {name!r}, got {rest[0][1]!r}")
    options: list[tuple[str, Value]] = []
    i = 1
    if want(i, "an option or ')'", "(") == ("punct", ")"):
        i += 1
    else:
        while True:
            kind, key = want(i, "an option key", "(" if not options else ",")
            if kind != "word" or not _WORD.match(key):
                raise ValueError(f"spec {text!r}: expected an option key (a lower-case word), got {key!r}")
            if want(i + 1, "'='", key) != ("punct", "="):
                raise ValueError(f"spec {text!r}: expected '=' after {key!r}, got {rest[i + 1][1]!r}")
            kind, token = want(i + 2, "a value (a word or a number)", f"{key}=")
            if kind not in ("word", "number"):
                raise ValueError(f"spec {text!r}: expected a value (a word or a number) after '{key}=', got {token!r}")
            if any(k == key for k, _ in options):
                raise ValueError(f"spec {text!r}: sets {key!r} twice")
            options.append((key, _value(token, kind == "number")))
            kind, token = want(i + 3, "',' or ')'", token)
            i += 4
            if token == ")":
                break
            if token != ",":
                raise ValueError(f"spec {text!r}: expected ',' or ')' after '{key}=...', got {token!r}")
    if i != len(rest):
        raise ValueError(f"spec {text!r}: unexpected {rest[i][1]!r} after ')'")
    return InterestSpec(name, tuple(options))


def register(name: str, build: Callable[[dict[str, Value], Mapping[str, Any]], Any], *,
             options: Mapping[str, Option] | None = None, description: str, tags: Iterable[str] = (),
             replace: bool = False) -> InterestEntry:
    """Registers an interest model under ``name``, so that specs may name it.

    Args:
        name: its spec name, a lower-case word (not a preset's name).
        build: ``build(options, context)`` (see :class:`InterestEntry`).
        options: its options by key (lower-case words), each an :class:`Option`.
        description: one line saying what it is.
        tags: the families it belongs to.
        replace: replace an entry of the same name (else a second registration is refused).

    Returns:
        The entry.

    Raises:
        ValueError: A malformed name, key, option or description, or a name already taken.

    Examples:
        >>> from curio.intrinsic import UniformInterest
        >>> _ = register("coin", lambda options, context: UniformInterest, description="uniform choice, one model",
        ...              tags=("baseline",), replace=True)
        >>> interest_from_spec("coin").__name__
        'UniformInterest'
        >>> unregister("coin")
    """
    if not isinstance(name, str) or not _WORD.match(name):
        raise ValueError(f"name must be a lower-case word ([a-z][a-z0-9_]*), got {name!r}")
    if name in _PRESETS:
        raise ValueError(f"name {name!r} is a preset's; choose another")
    if name in _ENTRIES and not replace:
        raise ValueError(f"an interest model named {name!r} is already registered (pass replace=True to replace it)")
    if not callable(build):
        raise ValueError(f"build must be a callable (options, context) -> interest, got {type(build).__name__}")
    options = dict(options or {})
    for key, opt in options.items():
        if not isinstance(key, str) or not _WORD.match(key) or not isinstance(opt, Option):
            raise ValueError(f"options must map lower-case words to Option, got {key!r}: {opt!r}")
        if not opt.accepts(opt.default):
            raise ValueError(f"option {key!r}'s default {opt.default!r} is not among the values it accepts "
                             f"({opt.describe()})")
    if not isinstance(description, str) or not description.strip() or "\n" in description:
        raise ValueError("description must be one non-empty line")
    entry = InterestEntry(name, build, options, description.strip(), frozenset(tags))
    _ENTRIES[name] = entry
    return entry


def unregister(name: str) -> None:
    """Removes a registered model or preset (and the presets that read as that model).

    Raises:
        ValueError: No model or preset is named ``name``.
    """
    if name in _PRESETS:
        del _PRESETS[name]
        return
    if name not in _ENTRIES:
        raise ValueError(f"no interest model or preset is named {name!r}; the names are {', '.join(registered_names())}")
    del _ENTRIES[name]
    for preset in [p for p, (spec, _) in _PRESETS.items() if spec.name == name]:
        del _PRESETS[preset]


def register_preset(name: str, spec: str, description: str) -> None:
    """Gives a spec a short name: the preset is read as ``spec`` (options written after it override its own).

    Raises:
        ValueError: A malformed name or description, a name already taken, or a spec that does not resolve.
    """
    if not isinstance(name, str) or not _WORD.match(name) or name in _ENTRIES or name in _PRESETS:
        raise ValueError(f"preset name must be a lower-case word not yet taken, got {name!r}")
    if not isinstance(description, str) or not description.strip() or "\n" in description:
        raise ValueError("description must be one non-empty line")
    _PRESETS[name] = (resolve_spec(spec), description.strip())


def registered_names() -> tuple[str, ...]:
    """The registered models' names, then the presets', each in registration order."""
    return (*_ENTRIES, *_PRESETS)


def interest_entry(spec: str | InterestSpec) -> InterestEntry:
    """The registry's entry of the model a spec names (a preset's model for a preset).

    Raises:
        ValueError: The spec does not resolve (see :func:`resolve_spec`).
    """
    return _ENTRIES[resolve_spec(spec).name]


def resolve_spec(spec: str | InterestSpec) -> InterestSpec:
    """The canonical spec: presets expanded, each option checked, defaults dropped, keys sorted.

    Raises:
        ValueError: An unknown name (the message lists the names), an option the model does not have (it lists
            the model's options) or a value it does not accept (it lists those accepted).

    Examples:
        >>> str(resolve_spec("iac(pick=spread, floor=0.01, young=zero)"))
        'iac(floor=0.01, pick=spread)'
        >>> resolve_spec("iac(pick=far)")
        Traceback (most recent call last):
        ...
        ValueError: spec 'iac(pick=far)': option pick of 'iac' takes random|spread, got far
    """
    parsed = spec if isinstance(spec, InterestSpec) else parse_spec(spec)
    options = dict(parsed.options)
    name = parsed.name
    if name in _PRESETS:
        preset = _PRESETS[name][0]
        name, options = preset.name, {**dict(preset.options), **options}
    entry = _ENTRIES.get(name)
    if entry is None:
        raise ValueError(f"spec {str(spec)!r}: no interest model is named {parsed.name!r}; the names are "
                         f"{', '.join(registered_names())}")
    for key, value in options.items():
        opt = entry.options.get(key)
        if opt is None:
            accepted = ", ".join(entry.options) or "none"
            raise ValueError(f"spec {str(spec)!r}: {name!r} has no option {key!r}; its options are {accepted}")
        if not opt.accepts(value):
            raise ValueError(f"spec {str(spec)!r}: option {key} of {name!r} takes {opt.describe()}, got {_format(value)}")
    numbers = {k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v for k, v in options.items()}
    kept = tuple(sorted((k, v) for k, v in numbers.items()
                        if v != entry.options[k].default or type(v) is not type(entry.options[k].default)))
    return InterestSpec(name, kept)


def canonical_spec(spec: str | InterestSpec) -> str:
    """The canonical form of a spec, as a string: a stable key for a model and its options.

    Examples:
        >>> canonical_spec("uniform( partition = iac )"), canonical_spec("iac_esf")
        ('uniform(partition=iac)', 'iac(floor=0.01, histories=own, pick=spread, split=errors)')
    """
    return str(resolve_spec(spec))


def interest_from_spec(spec: str | InterestSpec, **context: Any) -> Any:
    """What :class:`~curio.intrinsic.RegionLearner` takes as ``interest`` for a spec.

    Args:
        spec: a spec (or a preset's name).
        **context: what a model needs beyond its options (the oracle: ``worth``).

    Raises:
        ValueError: The spec does not resolve, or the model refuses its options or context.

    Examples:
        >>> interest_from_spec("iac").__name__
        'IAC'
        >>> interest_from_spec("iac(split=errors)").keywords
        {'split': 'errors'}
    """
    resolved = resolve_spec(spec)
    entry = _ENTRIES[resolved.name]
    options = {k: opt.default for k, opt in entry.options.items()}
    options.update(resolved.options)
    return entry.build(options, context)


def describe_registry() -> str:
    """The registered models (name, options, description, tags) and the presets, as text for a terminal."""
    lines = ["Interest models (a spec: NAME or NAME(OPTION=VALUE, ...); defaults in [brackets]):"]
    for entry in _ENTRIES.values():
        tags = f"  (tags: {', '.join(sorted(entry.tags))})" if entry.tags else ""
        lines.append(f"  {entry.name:<10} {entry.description}{tags}")
        for key, opt in entry.options.items():
            lines.append(f"  {'':<10}   {key}={opt.describe()} [{_format(opt.default)}]{': ' + opt.doc if opt.doc else ''}")
    if _PRESETS:
        lines.append("Presets:")
        for name, (spec, description) in _PRESETS.items():
            lines.append(f"  {name:<10} = {spec}: {description}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------- the models

def _partial(cls: type, options: Mapping[str, Value], defaults: Mapping[str, Value]) -> Any:
    """``cls``, or ``functools.partial(cls, **changed)`` where options differ from ``defaults``."""
    changed = {k: v for k, v in options.items() if v != defaults[k] or type(v) is not type(defaults[k])}
    return functools.partial(cls, **changed) if changed else cls


_IAC_DEFAULTS = {f: getattr(IACOptions(kappa=2, tau=1, theta=1), f)
                 for f in ("histories", "pick", "young", "split", "floor", "progress")}
_SPLIT = Option("outcomes", words=("outcomes", "errors"), doc="what criterion Gamma divides")

register(
    "iac",
    lambda options, context: _partial(IAC, options, _IAC_DEFAULTS),
    options={
        "histories": Option("inherit", words=("inherit", "own"), doc="what a split's children start from"),
        "pick": Option("random", words=("random", "spread"), doc="which candidate of the best region"),
        "young": Option("zero", words=("zero", "halved"), doc="progress of a history of at most tau errors"),
        "split": _SPLIT,
        "floor": Option(None, words=(None,), number=(0.0, 1.0), doc="progress at or below floor x mean error is 0"),
        "progress": Option("absolute", words=("absolute", "relative", "standardized"), doc="how progress is ranked"),
    },
    description="Intelligent Adaptive Curiosity (the paper's with no option): epsilon-greedy on learning progress",
    tags=("iac", "learning_progress", "regions"),
)
register(
    "riac",
    lambda options, context: _partial(RIAC, options, {"absolute": True}),
    options={"absolute": Option(True, words=(True, False), doc="interest |progress| (else progress clipped at 0)")},
    description="R-IAC-style: split where progress differs most, choose a region in proportion to progress",
    tags=("learning_progress", "regions"),
)
register(
    "error_max",
    lambda options, context: _partial(ErrorMaxInterest, options, {"split": "outcomes"}),
    options={"split": _SPLIT},
    description="error maximisation: epsilon-greedy on the region's recent mean error (novelty)",
    tags=("error", "regions"),
)


def _uniform(options: Mapping[str, Value], context: Mapping[str, Any]) -> Any:
    if options["partition"] is None and options["split"] != "outcomes":
        raise ValueError("uniform: split=errors needs partition=iac (one region is never split)")
    return functools.partial(UniformInterest, partition=options["partition"] == "iac",
                             **({"split": options["split"]} if options["split"] != "outcomes" else {}))


register(
    "uniform",
    _uniform,
    options={"partition": Option(None, words=(None, "iac"), doc="one model, or IAC's regions' models"),
             "split": _SPLIT},
    description="uniform random choice, with one model or with IAC's partition (the paper's baselines)",
    tags=("uniform", "baseline"),
)


def _oracle(options: Mapping[str, Value], context: Mapping[str, Any]) -> Any:
    worth = context.get("worth")
    if worth is None:
        raise ValueError("oracle needs a worth (commands [n, d] -> bool [n]): the commands worth learning")
    return functools.partial(OracleInterest, worth=worth)


register(
    "oracle",
    _oracle,
    description="told which commands are worth learning (a bound on allocation, not curiosity)",
    tags=("bound", "regions"),
)

register_preset("iac_esf", "iac(histories=own, pick=spread, split=errors, floor=0.01)",
                "IAC with own histories, spread picks, the errors' partition and a floor (curio's recommended variant)")
