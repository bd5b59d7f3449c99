"""The curiosity experiment's methods: their names, the families they fall in, and their interest models.

One place for every list of methods, so that a method appended to
:data:`ALL_METHODS` joins its families by its name: :data:`IAC_FAMILY` (named
``active...``) and :data:`FLOOR_METHODS` (names holding ``floor``). What each
method is: :func:`curio.experiments.interest_factory`.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import torch

from curio.envs import PushCommandSpace, Scenario, check_scenario
from curio.intrinsic import IAC, RIAC, ErrorMaxInterest, OracleInterest, UniformInterest

__all__ = ["METHODS", "ALL_METHODS", "FLOOR_METHODS", "IAC_FAMILY", "interest_factory"]

# The default methods (the paper's Table 1 and its baselines) and every method a run may hold; a
# method's index in ALL_METHODS seeds its learner (the first three keep the seeds they always had).
METHODS: tuple[str, ...] = ("active", "random", "random_regions")
ALL_METHODS: tuple[str, ...] = ("active", "random", "random_regions", "riac", "error_max", "active_own", "active_spread",
                                 "active_own_spread", "oracle", "active_own_spread_young", "active_esplit",
                                 "active_own_spread_esplit", "active_own_spread_floor", "active_own_spread_esplit_floor",
                                 "random_regions_esplit", "active_own_spread_esplit_floor_rel",
                                 "active_own_spread_esplit_floor_std", "active_esplit_floor", "active_spread_esplit_floor")
# The methods whose greedy choice has a floor (IACOptions.floor, 0.01 unless CuriosityConfig.floor says otherwise).
FLOOR_METHODS: tuple[str, ...] = tuple(m for m in ALL_METHODS if "floor" in m)
IAC_FAMILY: tuple[str, ...] = tuple(m for m in ALL_METHODS if m.startswith("active"))
"""The methods that are IAC or a variant of it (in the order of :data:`ALL_METHODS`): the paired
statistics' thresholds (:func:`~curio.experiments.paired_statistics`) are checked for the reference if it is one."""


class _InSector:
    """An oracle's ``worth``: the commands of a :class:`~curio.envs.PushCommandSpace` that start at given positions."""

    def __init__(self, space: PushCommandSpace, positions: Sequence[int]) -> None:
        self._space = space
        self._keep = torch.tensor([p in set(positions) for p in space.start_positions])

    def __call__(self, commands: torch.Tensor) -> torch.Tensor:
        return self._keep[self._space.start_indices(commands)]


def interest_factory(method: str, scenario: Scenario | str | None = None, floor: float | None = None) -> Any:
    """The :class:`~curio.intrinsic.RegionLearner` ``interest`` of a method (None: IAC, the paper's).

    Args:
        method: one of :data:`ALL_METHODS`.
        scenario: the run's scenario; only ``"oracle"`` reads it (its greedy pushes go to the scenario's
            learnable sector, :class:`~curio.intrinsic.OracleInterest`).
        floor: the floor of a method of :data:`FLOOR_METHODS` instead of its 0.01 (None: 0.01); the other
            methods ignore it (:attr:`CuriosityConfig.floor` refuses a run without such a method).

    Raises:
        ValueError: ``method`` is not one of :data:`ALL_METHODS`, or it is ``"oracle"`` and the scenario has
            no sectors.

    Examples:
        >>> interest_factory("active") is None, interest_factory("riac").__name__
        (True, 'RIAC')
        >>> interest_factory("oracle", "distractor").func.__name__
        'OracleInterest'
        >>> interest_factory("active_own_spread_esplit_floor", floor=0.003).keywords["floor"]
        0.003
    """
    if method not in ALL_METHODS:
        raise ValueError(f"method must be one of {list(ALL_METHODS)}, got {method!r}")
    if floor is not None and method in FLOOR_METHODS:
        return functools.partial(interest_factory(method), floor=floor)
    if method == "oracle":
        spec = check_scenario(scenario)
        if spec.is_paper:
            raise ValueError(f"method 'oracle' needs a scenario with sectors (e.g. 'distractor'), got {spec.name!r}: "
                             "it chooses the learnable sector, and in the paper's every push is learnable")
        return functools.partial(OracleInterest, worth=_InSector(PushCommandSpace(), spec.positions("learnable")))
    return {"active": None, "riac": RIAC, "error_max": ErrorMaxInterest,
            "active_own": functools.partial(IAC, histories="own"),
            "active_spread": functools.partial(IAC, pick="spread"),
            "active_own_spread": functools.partial(IAC, histories="own", pick="spread"),
            "active_own_spread_young": functools.partial(IAC, histories="own", pick="spread", young="halved"),
            "active_esplit": functools.partial(IAC, split="errors"),
            "active_own_spread_esplit": functools.partial(IAC, histories="own", pick="spread", split="errors"),
            "active_own_spread_floor": functools.partial(IAC, histories="own", pick="spread", floor=0.01),
            "active_own_spread_esplit_floor": functools.partial(IAC, histories="own", pick="spread", split="errors",
                                                                floor=0.01),
            "active_own_spread_esplit_floor_rel": functools.partial(IAC, histories="own", pick="spread",
                                                                    split="errors", floor=0.01, progress="relative"),
            "active_own_spread_esplit_floor_std": functools.partial(IAC, histories="own", pick="spread",
                                                                    split="errors", floor=0.01,
                                                                    progress="standardized"),
            "active_esplit_floor": functools.partial(IAC, split="errors", floor=0.01),
            "active_spread_esplit_floor": functools.partial(IAC, pick="spread", split="errors", floor=0.01),
            "random_regions": functools.partial(UniformInterest, partition=True),
            "random_regions_esplit": functools.partial(UniformInterest, partition=True, split="errors"),
            "random": functools.partial(UniformInterest, partition=False)}[method]
