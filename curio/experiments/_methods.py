"""The curiosity experiment's methods: interest-model specs, read through the registry of :mod:`curio.intrinsic`.

A method is a spec (``iac``, ``iac(split=errors, floor=0.01)``, ``uniform(partition=iac)``, a preset such as
``iac_esf``, or any model a user registered with :func:`curio.intrinsic.register`). The names the experiment
used before specs existed (``active``, ``random``, ``active_own_spread_esplit_floor``, ...) are *aliases*:
each is read as the spec :data:`ALIASES` gives it, so run folders and code written with them keep working
and keep their names (a run's files are named by the method as it was written). :data:`ALL_METHODS`,
:data:`METHODS`, :data:`FLOOR_METHODS` and :data:`IAC_FAMILY` list those old names, their families read from
the registry's tags and options, not from the names.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import torch

from curio.envs import PushCommandSpace, Scenario, check_scenario
from curio.intrinsic import canonical_spec, describe_registry, interest_entry, interest_from_spec, resolve_spec

__all__ = ["ALIASES", "METHODS", "ALL_METHODS", "FLOOR_METHODS", "IAC_FAMILY", "check_methods", "describe_methods",
           "interest_factory", "method_model", "method_options", "method_spec", "method_tags"]

ALIASES: dict[str, str] = {
    "active": "iac",
    "random": "uniform",
    "random_regions": "uniform(partition=iac)",
    "riac": "riac",
    "error_max": "error_max",
    "active_own": "iac(histories=own)",
    "active_spread": "iac(pick=spread)",
    "active_own_spread": "iac(histories=own, pick=spread)",
    "oracle": "oracle",
    "active_own_spread_young": "iac(histories=own, pick=spread, young=halved)",
    "active_esplit": "iac(split=errors)",
    "active_own_spread_esplit": "iac(histories=own, pick=spread, split=errors)",
    "active_own_spread_floor": "iac(floor=0.01, histories=own, pick=spread)",
    "active_own_spread_esplit_floor": "iac_esf",
    "random_regions_esplit": "uniform(partition=iac, split=errors)",
    "active_own_spread_esplit_floor_rel": "iac_esf(progress=relative)",
    "active_own_spread_esplit_floor_std": "iac_esf(progress=standardized)",
    "active_esplit_floor": "iac(floor=0.01, split=errors)",
    "active_spread_esplit_floor": "iac(floor=0.01, pick=spread, split=errors)",
}
"""The experiment's older method names and the specs they are read as (in the order the names were added)."""

# The default methods (the paper's Table 1 and its baselines) and every older name a run may hold.
METHODS: tuple[str, ...] = ("active", "random", "random_regions")
ALL_METHODS: tuple[str, ...] = tuple(ALIASES)


def method_spec(method: str) -> str:
    """The canonical spec of a method: an alias's spec, or the method itself, resolved.

    Raises:
        ValueError: ``method`` is neither an alias nor a spec that resolves.

    Examples:
        >>> method_spec("random_regions"), method_spec("iac(pick=random)")
        ('uniform(partition=iac)', 'iac')
    """
    if not isinstance(method, str):
        raise ValueError(f"method must be a spec (a string like 'iac' or 'iac(floor=0.01)'), got {type(method).__name__}")
    return canonical_spec(ALIASES.get(method, method))


def method_tags(method: str) -> frozenset[str]:
    """The families of a method's interest model (the registry's tags), e.g. ``"iac"`` for IAC and its variants.

    Examples:
        >>> sorted(method_tags("active_own_spread_esplit_floor"))
        ['iac', 'learning_progress', 'regions']
    """
    return interest_entry(method_spec(method)).tags


def method_model(method: str) -> str:
    """The registered name of a method's interest model, e.g. ``"uniform"`` for ``random_regions``.

    Examples:
        >>> method_model("random_regions"), method_model("iac(floor=0.01)"), method_model("iac_esf")
        ('uniform', 'iac', 'iac')
    """
    return resolve_spec(method_spec(method)).name


def method_options(method: str) -> dict[str, Any]:
    """The options a method's spec sets (the defaults left out), e.g. ``{"floor": 0.01}``.

    Examples:
        >>> method_options("active_esplit_floor")
        {'floor': 0.01, 'split': 'errors'}
    """
    return dict(resolve_spec(method_spec(method)).options)


# The methods whose greedy choice has a floor (IACOptions.floor, 0.01 unless CuriosityConfig.floor says otherwise).
FLOOR_METHODS: tuple[str, ...] = tuple(m for m in ALL_METHODS if method_options(m).get("floor") is not None)
IAC_FAMILY: tuple[str, ...] = tuple(m for m in ALL_METHODS if "iac" in method_tags(m))
"""The methods whose interest model is IAC or a variant of it (the registry's tag ``"iac"``), in the order of
:data:`ALL_METHODS`."""


def check_methods(methods: Sequence[str]) -> tuple[str, ...]:
    """Checks a list of methods (specs or aliases) and returns it as a tuple, as written.

    Raises:
        ValueError: ``methods`` is empty or not a sequence of strings, a method does not resolve (the message
            names it and what is accepted), or two methods are the same model (the same canonical spec).

    Examples:
        >>> check_methods(["active", "iac(floor=0.01)"])
        ('active', 'iac(floor=0.01)')
        >>> check_methods(["active", "iac"])
        Traceback (most recent call last):
        ...
        ValueError: methods 'active' and 'iac' are the same interest model, iac
    """
    if isinstance(methods, str) or not isinstance(methods, Sequence) or not methods:
        raise ValueError(f"methods must be a non-empty list of specs (e.g. ['iac', 'uniform']), got {methods!r}")
    seen: dict[str, str] = {}
    for method in methods:
        spec = method_spec(method)
        if spec in seen:
            raise ValueError(f"methods {seen[spec]!r} and {method!r} are the same interest model, {spec}")
        seen[spec] = method
    return tuple(methods)


def describe_methods() -> str:
    """What ``--list-methods`` prints: the registry's models and presets, then the older names' specs."""
    width = max(map(len, ALIASES))
    aliases = "\n".join(f"  {name:<{width}} = {spec}" for name, spec in ALIASES.items())
    return f"{describe_registry()}\nOlder names, read as these specs:\n{aliases}"


class _InSector:
    """An oracle's ``worth``: the commands of a :class:`~curio.envs.PushCommandSpace` that start at given positions."""

    def __init__(self, space: PushCommandSpace, positions: Sequence[int]) -> None:
        self._space = space
        self._keep = torch.tensor([p in set(positions) for p in space.start_positions])

    def __call__(self, commands: torch.Tensor) -> torch.Tensor:
        return self._keep[self._space.start_indices(commands)]


def interest_factory(method: str, scenario: Scenario | str | None = None, floor: float | None = None) -> Any:
    """The :class:`~curio.intrinsic.RegionLearner` ``interest`` of a method (a spec or an older name).

    Args:
        method: a spec (see :func:`curio.intrinsic.resolve_spec`) or a name of :data:`ALIASES`.
        scenario: the run's scenario; only the oracle reads it (its greedy pushes go to the scenario's
            learnable sector, :class:`~curio.intrinsic.OracleInterest`).
        floor: the floor of a method whose spec sets one, instead of the spec's (None: the spec's); a method
            without a floor ignores it (:attr:`CuriosityConfig.floor` refuses a run without such a method).

    Raises:
        ValueError: ``method`` does not resolve, or it is the oracle and the scenario has no sectors.

    Examples:
        >>> interest_factory("active").__name__, interest_factory("riac").__name__
        ('IAC', 'RIAC')
        >>> interest_factory("oracle", "distractor").func.__name__
        'OracleInterest'
        >>> interest_factory("active_own_spread_esplit_floor", floor=0.003).keywords["floor"]
        0.003
    """
    spec = resolve_spec(method_spec(method))
    if floor is not None and method_options(method).get("floor") is not None:
        spec = dataclasses.replace(spec, options=tuple(sorted({**dict(spec.options), "floor": float(floor)}.items())))
    context: dict[str, Any] = {}
    if spec.name == "oracle":
        scene = check_scenario(scenario)
        if scene.is_paper:
            raise ValueError(f"method {method!r} needs a scenario with sectors (e.g. 'distractor'), got "
                             f"{scene.name!r}: it chooses the learnable sector, and in the paper's every push is learnable")
        context["worth"] = _InSector(PushCommandSpace(), scene.positions("learnable"))
    return interest_from_spec(spec, **context)

