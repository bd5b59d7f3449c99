"""The curiosity experiment's settings: :class:`CuriosityConfig`, checked once where it is made."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
from typing import Any, ClassVar

import torch

from curio._checks import is_finite_number, is_int
from curio.envs import (
    SCENARIOS,
    Scenario,
    check_scenario,
    check_start_positions,
)
from curio.experiments._methods import (
    FLOOR_METHODS,
    METHODS,
    check_methods,
    method_model as _model_name,
    method_options,
)
from curio.experiments._metrics import check_logger
from curio.experiments._stats import (
    MAX_RESAMPLES,
)
from curio.intrinsic import LearnerOptions
from curio.intrinsic._iac import MAX_CANDIDATES


# Settings that cannot change a run's results: they are not stored, may differ on resume.
RESUME_FREE: tuple[str, ...] = ("out", "progress", "workers", "device", "logger")
# Settings stored only when set (not None), so that runs written before they existed keep their digest.
_STORED_IF_SET: tuple[str, ...] = ("observation_noise", "unlearnable_positions", "trivial_positions",
                                    "consolidate_min_pushes", "hidden_size", "floor")


# The rule of each scalar setting: "int" or "num" (a finite number) in an interval (a bound left out: none), "bool";
# a leading "?" also accepts None. The upper bounds of the sizes are far above any real run: beyond them a run
# would only exhaust memory or time; D_0 needs 4 pushes (a tenth is held out for early stopping).
_SCALAR_RULES: dict[str, str] = {
    "seeds": "int[1,10000]", "seed_offset": f"int[0,{10**6}]", "heldout_seed": f"int[0,{10**6}]",
    "d0_size": f"int[4,{10**6}]", "iterations": f"int[1,{10**6}]", "test_size": f"int[1,{10**6}]",
    "curve_every": f"int[1,{10**6}]", "checkpoint_every": f"int[1,{10**6}]", "offline_max_epochs": f"int[1,{10**6}]",
    "bootstrap_resamples": f"int[1,{MAX_RESAMPLES}]", "n_candidates": f"int[1,{MAX_CANDIDATES}]",
    "updates_per_push": "int[1,10000]", "batch_size": "int[1,100000]", "kappa": f"int[2,{10**6}]",
    "hidden_size": "?int[1,1024]", "workers": "?int[1,]", "consolidate_epochs": "int[0,]",
    "consolidate_min_pushes": "?int[1,]", "epsilon": "num[0,1]", "floor": "?num[0,1]", "lr": "num(0,]",
    "consolidate_lr": "?num(0,]", "consolidate_lr_decay": "?num(0,1]", "consolidate_holdout": "num[0,1)",
    "replay_d0": "bool", "progress": "bool",
}
_RULE = re.compile(r"(int|num)([\[(])(\d+),(\d*)([\])])")


def _check_scalar(cfg: Any, name: str, rule: str) -> None:
    """Refuse (ValueError naming ``CuriosityConfig.<name>`` and what it accepts) a value outside its rule."""
    value, optional = getattr(cfg, name), rule.startswith("?")
    if optional and value is None:
        return
    if rule == "bool":
        ok, what = isinstance(value, bool), "a bool"
    else:
        kind, low_bracket, low, high, high_bracket = _RULE.fullmatch(rule.lstrip("?")).groups()  # type: ignore[union-attr]
        lo, hi = int(low), int(high) if high else None
        ok = ((is_int(value) if kind == "int" else is_finite_number(value))
              and (value > lo if low_bracket == "(" else value >= lo)
              and (hi is None or (value < hi if high_bracket == ")" else value <= hi)))
        noun = "an int" if kind == "int" else "a number" if hi is not None else "a finite number"
        what = (f"{noun} {'>' if low_bracket == '(' else '>='} {lo}" if hi is None
                else f"{noun} in {low_bracket}{lo}, {hi}{high_bracket}")
    if not ok:
        raise ValueError(f"CuriosityConfig.{name} must be {'None or ' if optional else ''}{what}, got {value!r}")


# D_0's start positions: the front ones and the back-up ones, so that the
# offline machine sees both slides and flips; the back-down and back-centre
# positions (10-15: slides away from the arm and tips) are new in D_1.
D0_POSITIONS: tuple[int, ...] = (1, 2, 3, 4, 5, 6, 7, 8, 9, 16, 17, 18)


@dataclasses.dataclass
class CuriosityConfig:
    """Settings of the curiosity experiment.

    Attributes:
        out: folder for everything the experiment writes.
        seeds: number of seeds (``seed_offset``, ``seed_offset + 1``, ...); each has its own D_0,
            offline model and loops. At most 10000.
        seed_offset: the first seed. Settings tuned on some seeds are reported on others:
            e.g. tune with ``seed_offset=100`` and report with the default 0. Each random
            stream of a seed (its D_0, offline model, each loop's learner, environment and
            consolidation) is derived from the seed, what the stream is for and the method
            (:mod:`curio.experiments._seeds`), so seed 3 gives the same results in every run
            that holds it, whatever the other seeds and methods beside it.
        heldout_seed: the seed of the held-out set (one set for every seed of the run): a
            tuning run may take another so that it never scores on the reported set.
        scenario: the push scenario (``"paper"``: the paper's; ``"distractor"``: unlearnable,
            learnable and trivial sectors, :meth:`curio.envs.Scenario.distractor`). D_0, the
            held-out set and every loop's pushes come from it.
        observation_noise: the unlearnable sector's observation noise (position SD in m,
            yaw SD in rad; :attr:`curio.envs.Scenario.observation_noise`) instead of the
            scenario's own; None: the scenario's. Only outside the paper's scenario.
        unlearnable_positions: the start positions of the unlearnable sector instead of the
            scenario's (the distractor's left column, 1 4 7 10 13 16); None: the scenario's.
            Only outside the paper's scenario; disjoint from the trivial sector's, and at
            least one position must stay learnable. With this or ``trivial_positions`` the
            scenario's name becomes ``"<scenario>-custom"``.
        trivial_positions: the start positions of the trivial sector instead of the
            scenario's (the distractor's right column, 3 6 9 12 15 18); None: the scenario's.
            Only outside the paper's scenario.
        d0_size: pushes in D_0 (4 to 10**6).
        d0_positions: start positions of D_0 (the offline machine's subset).
        iterations: active iterations I (pushes in D_1; at most 10**6).
        test_size: held-out uniformly random pushes over all positions (one set for all seeds; at most 10**6).
        methods: the loops to run, one per interest model, each a spec of the registry
            (:func:`curio.intrinsic.describe_registry`: ``iac``, ``iac(split=errors, floor=0.01)``,
            ``uniform(partition=iac)``, ``alp_gmm``, ``oracle`` outside the paper's scenario, ...) or an
            older method name read as its spec (:data:`curio.experiments.ALIASES`: ``active`` is ``iac``,
            ``random_regions`` is ``uniform(partition=iac)``); ``curiosity_collect.py --list-methods`` prints
            them all. Two methods of the same canonical spec are refused. All run on the same seeds, D_0s
            and held-out set; a loop's random streams derive from its canonical spec, so ``active`` and
            ``iac`` are the same loop.
        curve_every: every this many pushes (and at the last one) each loop scores its
            machine on the held-out pushes: the learning curves (at most 10**6; above ``iterations``
            the curve has only its first and last points).
        budgets: the push counts at which the paired statistics compare the methods (those
            that are points of the curves, i.e. multiples of ``curve_every`` up to
            ``iterations``; the last push is always one).
        bootstrap_resamples: resamples of the bootstrap confidence intervals (seeded; at most 10**7).
        kappa: split threshold (the original: pushes / 18, at least 4; here 2 to 10**6).
        epsilon: probability of a random command in the active loop.
        floor: the floor of the methods that have one (those whose name holds ``floor``:
            :attr:`curio.intrinsic.IACOptions.floor`, a number in [0, 1]) instead of their 0.01
            (None: 0.01; stored only when set, so that runs written before it keep their digest).
            Only with such a method in ``methods``.
        n_candidates: random candidates ranked by learning progress (at most 10**7).
        updates_per_push: gradient updates of a region's model per push (at most 10**4). The
            experiment's 32 differs from :class:`~curio.intrinsic.LearnerOptions`' 4.
        batch_size: pushes per update (the new one plus replayed ones; at most 10**5). The
            experiment's 16 differs from :class:`~curio.intrinsic.LearnerOptions`' 8.
        error_timing: record errors before or after the update (before/after).
        lr: learning rate of the region models (Adam).
        replay_d0: region models also replay the D_0 pushes that lie in their region.
        consolidate_epochs: after the loop, train each region model this many
            epochs on all the pushes of its region, D_0's included with
            ``replay_d0`` (beyond the paper; the same pass for every method:
            the one-model baseline trains on D_0 plus its D_1). 0: none. The
            default, 150 epochs at lr 0.03 and decay 0.99 with
            ``consolidate_min_pushes`` 32, is the setting that
            ``scripts/tune_consolidation.py`` chooses on seeds 100-105 (its
            measurements: docs/results.md). The library's
            :class:`~curio.intrinsic.LearnerOptions` has no pass by default (0 epochs, at
            the region models' lr and decay, every region).
        consolidate_lr: learning rate of that pass (None: ``lr``).
        consolidate_lr_decay: factor on that pass's learning rate after each
            epoch (None: the region models' 0.98).
        consolidate_holdout: share of a region's pushes held out to pick the
            pass's best epoch (0: the epoch with the lowest error on all of them).
        consolidate_min_pushes: regions with fewer pushes (D_0's included) keep
            their models through that pass (None: every region is consolidated,
            as in runs written before this setting existed).
        offline: a world-model checkpoint to use as the offline machine (default: train one on D_0).
        offline_max_epochs: epoch cap of the offline training (at most 10**6).
        hidden_size: LSTM memory blocks of the offline machine, and so of every
            region model and one-model baseline, which start as its copies (None:
            the world model's default, 10, the paper's). Not with ``offline``
            (a checkpoint has its own).
        checkpoint_every: save a loop's state every this many pushes (at most 10**6).
        workers: processes for the loops (default: all cores).
        device: where the world models train and are evaluated (cpu, cuda, cuda:1, ...);
            off the CPU the loops run one after another in this process.
        progress: show progress bars.
        logger: where the metrics go as they happen (:mod:`curio.experiments._metrics`): ``csv``
            (into ``metrics/`` folders of the run), ``tensorboard``, ``wandb`` or ``mlflow`` (each
            when its package is installed), or ``none``. It cannot change the results.
    """

    GROUPS: ClassVar[dict[str, tuple[str, ...]]] = {
        "scenario": ("scenario", "observation_noise", "unlearnable_positions", "trivial_positions"),
        "data": ("d0_size", "d0_positions", "test_size", "heldout_seed"),
        "world_model": ("offline", "offline_max_epochs", "hidden_size"),
        "learner": ("iterations", "kappa", "epsilon", "n_candidates", "updates_per_push", "batch_size", "error_timing",
                    "lr", "replay_d0"),
        "methods": ("methods", "floor"),
        "consolidation": ("consolidate_epochs", "consolidate_lr", "consolidate_lr_decay", "consolidate_holdout",
                          "consolidate_min_pushes"),
        "statistics": ("curve_every", "budgets", "bootstrap_resamples"),
        "run": ("out", "seeds", "seed_offset", "checkpoint_every", "workers", "device", "progress", "logger"),
    }
    """The settings by group: the sections of a config file (:func:`curio._cli.config_values`) and of ``--help``."""

    out: str = "runs/curiosity"
    seeds: int = 3
    seed_offset: int = 0
    heldout_seed: int = 0
    scenario: str = "paper"
    observation_noise: tuple[float, ...] | None = None
    unlearnable_positions: tuple[int, ...] | None = None
    trivial_positions: tuple[int, ...] | None = None
    d0_size: int = 500
    d0_positions: tuple[int, ...] = D0_POSITIONS
    iterations: int = 300
    test_size: int = 200
    methods: tuple[str, ...] = METHODS
    curve_every: int = 25
    budgets: tuple[int, ...] = (100, 200, 300)
    bootstrap_resamples: int = 10_000
    kappa: int = 17
    epsilon: float = 0.3
    floor: float | None = None
    n_candidates: int = 1000
    updates_per_push: int = 32
    batch_size: int = 16
    error_timing: str = "before"
    lr: float = 1e-2
    replay_d0: bool = True
    consolidate_epochs: int = 150
    consolidate_lr: float | None = 0.03
    consolidate_lr_decay: float | None = 0.99
    consolidate_holdout: float = 0.0
    consolidate_min_pushes: int | None = 32
    offline: str | None = None
    offline_max_epochs: int = 150
    hidden_size: int | None = None
    checkpoint_every: int = 20
    workers: int | None = None
    device: str = "cpu"
    progress: bool = True
    logger: str = "csv"

    def __post_init__(self) -> None:
        def fail(name: str, what: str) -> ValueError:
            return ValueError(f"CuriosityConfig.{name} must be {what}, got {getattr(self, name)!r}")

        if not isinstance(self.out, (str, os.PathLike)) or not str(self.out):
            raise fail("out", "a folder path")
        if isinstance(self.methods, str) or not isinstance(self.methods, (tuple, list)):
            raise fail("methods", "a non-empty list of interest-model specs (e.g. iac, 'iac(floor=0.01)', uniform) "
                       "or older method names (--list-methods)")
        try:
            self.methods = check_methods(self.methods)
        except ValueError as e:
            raise ValueError(f"CuriosityConfig.methods: {e}") from None
        if not isinstance(self.scenario, str) or self.scenario not in SCENARIOS:
            raise fail("scenario", f"one of {list(SCENARIOS)}")
        if any(_model_name(m) == "oracle" for m in self.methods) and self.scenario == "paper":
            raise ValueError("CuriosityConfig.methods may hold 'oracle' only in a scenario with sectors (scenario "
                             "'distractor'): it chooses the learnable sector, and in the paper's every push is learnable")
        if self.observation_noise is not None:
            if self.scenario == "paper":
                raise fail("observation_noise", "None in the paper's scenario (it has no unlearnable sector)")
            try:
                self.observation_noise = Scenario.distractor(observation_noise=tuple(self.observation_noise)).observation_noise
            except (TypeError, ValueError) as e:
                raise ValueError(f"CuriosityConfig.observation_noise: {e}") from None
        for name in ("unlearnable_positions", "trivial_positions"):
            value = getattr(self, name)
            if value is None:
                continue
            if self.scenario == "paper":
                raise fail(name, "None in the paper's scenario (it has no sectors; use scenario='distractor')")
            if isinstance(value, (str, bytes)) or not isinstance(value, (tuple, list)) or not value:
                raise fail(name, "None or a non-empty list of start positions in 1..18")
            try:
                positions = tuple(int(p) for p in check_start_positions(value))
            except (TypeError, ValueError) as e:
                raise ValueError(f"CuriosityConfig.{name}: {e}") from None
            if len(set(positions)) != len(positions):
                raise fail(name, "distinct start positions")
            setattr(self, name, tuple(sorted(positions)))
        if self.unlearnable_positions is not None or self.trivial_positions is not None:
            try:
                spec = self.scenario_spec()
            except ValueError as e:
                raise ValueError(f"CuriosityConfig.unlearnable_positions / trivial_positions: {e}") from None
            if not spec.positions("learnable"):
                raise ValueError("CuriosityConfig.unlearnable_positions and trivial_positions must leave at least one "
                                 f"start position learnable, got unlearnable {list(spec.unlearnable_positions)} and "
                                 f"trivial {list(spec.trivial_positions)}")
        for name, rule in _SCALAR_RULES.items():
            _check_scalar(self, name, rule)
        if (isinstance(self.budgets, str) or not isinstance(self.budgets, (tuple, list)) or not self.budgets
                or not all(is_int(b) and b >= 1 for b in self.budgets) or len(set(self.budgets)) != len(self.budgets)):
            raise fail("budgets", "a non-empty list of distinct ints >= 1")
        self.budgets = tuple(sorted(self.budgets))
        try:
            torch.device(self.device)
        except (RuntimeError, TypeError) as err:
            raise ValueError(f"CuriosityConfig.device must be a device string like 'cpu' or 'cuda', got {self.device!r}") from err
        if self.floor is not None:
            if not any(method_options(m).get("floor") is not None for m in self.methods):
                raise fail("floor", "None when no method has a floor (a spec with floor=F, e.g. 'iac(floor=0.01)', "
                           f"or one of {list(FLOOR_METHODS)})")
            self.floor = float(self.floor)
        if self.error_timing not in ("before", "after"):
            raise fail("error_timing", "'before' or 'after'")
        if self.offline is not None and (not isinstance(self.offline, str) or not self.offline):
            raise fail("offline", "None or the path of a world-model checkpoint")
        if self.hidden_size is not None and self.offline is not None:
            raise fail("hidden_size", "None when offline is given (the checkpoint has its own size)")
        try:
            self.d0_positions = tuple(int(p) for p in check_start_positions(self.d0_positions))
        except ValueError as e:
            raise ValueError(f"CuriosityConfig.d0_positions: {e}") from None
        if len(self.d0_positions) != len(set(self.d0_positions)):
            raise fail("d0_positions", "distinct start positions")
        self.methods = tuple(self.methods)
        try:
            check_logger(self.logger)
        except ValueError:
            raise fail("logger", "one of 'csv', 'tensorboard', 'wandb', 'mlflow' or 'none'") from None

    def stored(self) -> dict[str, Any]:
        """The settings that shape the results (what ``config.json`` holds): all but :data:`RESUME_FREE`.

        ``observation_noise``, ``unlearnable_positions``, ``trivial_positions``,
        ``consolidate_min_pushes``, ``hidden_size`` and ``floor`` are left out while they are
        None (the runs written before they existed keep their digest).
        """
        return {k: v for k, v in dataclasses.asdict(self).items()
                if k not in RESUME_FREE and not (k in _STORED_IF_SET and v is None)}

    def scenario_spec(self) -> Scenario:
        """The run's :class:`curio.envs.Scenario`: ``scenario`` with ``observation_noise`` and the sectors' positions if given.

        Examples:
            >>> cfg = CuriosityConfig(scenario="distractor", unlearnable_positions=(1, 4, 7, 10, 13, 16, 2, 5, 8))
            >>> spec = cfg.scenario_spec()
            >>> spec.name, spec.positions("learnable")
            ('distractor-custom', (11, 14, 17))
        """
        spec = check_scenario(self.scenario)
        if self.observation_noise is not None:
            spec = dataclasses.replace(spec, observation_noise=tuple(self.observation_noise))
        sectors = {name: tuple(getattr(self, name)) for name in ("unlearnable_positions", "trivial_positions")
                   if getattr(self, name) is not None}
        if sectors:
            spec = dataclasses.replace(spec, name=f"{spec.name}-custom", **sectors)
        return spec

    def digest(self) -> str:
        """SHA-256 of :meth:`stored`, recorded in every file the run writes."""
        return hashlib.sha256(json.dumps(self.stored(), sort_keys=True).encode()).hexdigest()

    @property
    def seed_list(self) -> list[int]:
        """The seeds of the run: ``seed_offset, ..., seed_offset + seeds - 1``."""
        return list(range(self.seed_offset, self.seed_offset + self.seeds))

    def curve_points(self) -> list[int]:
        """The push counts at which a loop scores its machine on the held-out set (0 and the last included)."""
        return sorted({0, *range(self.curve_every, self.iterations + 1, self.curve_every), self.iterations})

    def stat_budgets(self) -> list[int]:
        """The budgets of the paired statistics: those of ``budgets`` that are curve points, and the last push."""
        points = set(self.curve_points())
        return sorted({b for b in self.budgets if b in points} | {self.iterations})

    def learner_options(self, method: str) -> LearnerOptions:
        """The learner of a loop: an interest-driven one, or a random baseline."""
        uniform = _model_name(method) == "uniform"
        return LearnerOptions(
            kappa=self.kappa, epsilon=1.0 if uniform else self.epsilon, n_candidates=self.n_candidates,
            split=not (uniform and method_options(method).get("partition", "none") == "none"), updates_per_push=self.updates_per_push, batch_size=self.batch_size,
            error_timing=self.error_timing,  # type: ignore[arg-type]
            replay_prior=self.replay_d0, consolidate_epochs=self.consolidate_epochs,
            consolidate_lr=self.consolidate_lr, consolidate_lr_decay=self.consolidate_lr_decay,
            consolidate_holdout=self.consolidate_holdout, consolidate_min_pushes=self.consolidate_min_pushes or 1,
        )
