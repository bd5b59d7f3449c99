"""The names of the curiosity experiment's methods, and the families they fall in.

One place for every list of methods, so that a method appended to
:data:`ALL_METHODS` joins its families by its name: :data:`IAC_FAMILY` (named
``active...``) and :data:`FLOOR_METHODS` (names holding ``floor``). What each
method is: :func:`curio.experiments.interest_factory`.
"""

from __future__ import annotations

__all__ = ["METHODS", "ALL_METHODS", "FLOOR_METHODS", "IAC_FAMILY"]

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
"""The methods that are IAC or a variant of it (in the order of :data:`ALL_METHODS`): the issue's targets are
measured for the reference if it is one."""
