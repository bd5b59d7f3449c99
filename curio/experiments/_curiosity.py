"""The paper's section 7 end to end: offline machine on D_0, active IAC loop, Table 1.

For each seed: D_0 (pushes from a subset of start positions), the offline
model trained on it, then the 300-push loops over all 18 positions, one per
method (:data:`ALL_METHODS`, each an interest model of
:class:`~curio.intrinsic.RegionLearner`):

- ``active``: IAC (epsilon 0.3, greedy by learning progress) with region models;
- ``random``: uniformly random commands, one model (no partition);
- ``random_regions``: uniformly random commands with the region partition;
- ``riac``: R-IAC-style (:class:`~curio.intrinsic.RIAC`: split where the
  children's progress differs most, regions chosen in proportion to progress);
- ``error_max``: error maximisation (:class:`~curio.intrinsic.ErrorMaxInterest`);
- ``active_own``: IAC whose new regions keep their own samples' errors
  (``IAC(histories="own")``) instead of copies of the parent's;
- ``active_spread``: IAC whose greedy choice, in the region of the highest
  progress, is the candidate farthest from that region's pushes
  (``IAC(pick="spread")``) instead of a random one;
- ``active_own_spread``: both (``IAC(histories="own", pick="spread")``);
- ``active_own_spread_young``: ``active_own_spread`` whose young regions (at
  most tau samples) read their progress with the delay halved
  (``IAC(histories="own", pick="spread", young="halved")``) instead of 0;
- ``active_esplit`` and ``active_own_spread_esplit``: ``active`` and
  ``active_own_spread`` whose criterion Γ divides the prediction errors, not
  the outcomes (``IAC(split="errors")``);
- ``active_own_spread_floor`` and ``active_own_spread_esplit_floor``: those
  two whose greedy choice counts progress at or below 1 % of the mean error
  (and negative progress) as 0 (``IAC(floor=0.01)``);
- ``random_regions_esplit``: ``random_regions`` with the partition of
  ``split="errors"`` (``UniformInterest(split="errors")``), the rival that
  tells the choice of the ``esplit`` methods from their partition;
- ``active_own_spread_esplit_floor_rel``: ``active_own_spread_esplit_floor``
  whose greedy choice ranks the progress that clears the floor by the fraction
  by which the region's error fell (``IAC(progress="relative")``);
- ``active_own_spread_esplit_floor_std``: ``active_own_spread_esplit_floor``
  whose greedy choice ranks the progress that clears the floor in units of the
  spread of the errors it is read from (``IAC(progress="standardized")``);
- ``active_esplit_floor``: the paper's IAC (inherited histories, a random
  candidate of the best region) with the errors' partition and the floor
  (``IAC(split="errors", floor=0.01)``), and ``active_spread_esplit_floor``,
  the same with the spread choice (``IAC(pick="spread", split="errors",
  floor=0.01)``);

in the scenario ``cfg.scenario`` (the paper's, or ``"distractor"`` with
unlearnable and trivial sectors, :class:`curio.envs.Scenario`). Every
``cfg.curve_every`` pushes each loop scores its machine on the held-out
pushes (the learning curves, :mod:`curio.experiments._curves`), and the
paired statistics of active against each rival at several budgets are
written by :mod:`curio.experiments._stats`.

every loop starting from the offline model. The interest-driven loops are run
by a torchrl ``Collector`` driving a :class:`~curio.intrinsic.CuriosityPolicy`
(each push is chosen after the last); the uniform ones, whose commands do not
depend on their pushes, draw them ahead and simulate them on the batch path
(:class:`~curio.envs.PushSimulator`, bit-identical to the environment). A
consolidation pass after the loop (beyond the paper; on by default since stop
20, when a region must hold 32 pushes to take part: so tuned, it helped a little
on held-out pushes) trains each region model on all the pushes of its region, D_0's included
(:meth:`~curio.intrinsic.RegionLearner.consolidate`). Each machine is tested on
D_0 u D_1 of the active run (the paper's Table 1 protocol; D_1 is the data the
active loop made) and on a common held-out set of uniformly random pushes
over all positions (the same for every machine, so the comparison is fair).

Each loop checkpoints its whole state every few pushes; ``resume`` continues a
killed run to the same result as an uninterrupted one.

A run folder means what it says: ``config.json`` holds the settings that
shape the results (not the folder, the progress bar, the workers), so a run
resumes wherever its folder was copied. Every file the run reuses is checked
to be its own: the datasets' metadata (size, seed, start positions, scene),
and the offline models and loop states, which record a digest of the run's
settings, the method, the seed and the model they started from. Loop states
and results are curio tensor files (:mod:`curio._tensorfile`): tensors and
JSON, no pickle. ``machine.json`` lists the machine that started the run and
each that resumed it (CPU, vector extensions, library versions, the LSTM
kernel's flags): the same settings give other numbers on another machine. With
``engine="ray"`` the loops may run on other nodes; the file names the driver's.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import logging
import os
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from tqdm.auto import tqdm

import curio
from curio._checks import is_finite_number, is_int
from curio._io import atomic_write_text, check_closed, clean_leftovers, fresh_dir, read_json_marker
from curio._machine import record_machine
from curio._engine import Engine, make_engine
from curio._tensorfile import load_tensors, save_tensors
from curio._threads import torch_threads
from curio.envs import EPISODE_STEPS, PushCommandSpace, PushSimulator, SceneSpec, check_start_positions, collect_dataset, load_dataset, make_push_env
from curio.envs import OBSERVATION_KEYS, SCENARIOS, Scenario, action_to_command, check_scenario, load_dataset_metadata, push_task_of
from curio.experiments._curiosity_plots import write_figures
from curio.experiments._curves import learning_curves, write_curves
from curio.experiments._methods import ALL_METHODS, FLOOR_METHODS, IAC_FAMILY, METHODS, interest_factory
from curio.experiments._stats import MAX_RESAMPLES, format_statistics, paired_statistics, write_statistics
from curio.intrinsic import CuriosityPolicy, LearnerOptions, RegionLearner
from curio.intrinsic._iac import MAX_CANDIDATES
from curio.world_models import (
    LSTMWorldModel,
    fit,
    load_checkpoint,
    make_train_config,
    make_world_model,
    save_checkpoint,
    sequence_errors,
)

__all__ = ["METHODS", "ALL_METHODS", "FLOOR_METHODS", "D0_POSITIONS", "RESUME_FREE", "RUN_FORMAT", "CuriosityConfig", "run_loop", "run_curiosity_experiment",
           "load_config", "load_loop_result", "restore_learner", "format_table", "interest_factory", "push_positions"]

log = logging.getLogger("curio")

RUN_FORMAT = "curio.curiosity_run"
_RUN_VERSION = 1
# Settings that cannot change a run's results: they are not stored, may differ on resume.
RESUME_FREE: tuple[str, ...] = ("out", "progress", "workers", "device")
# Settings stored only when set (not None), so that runs written before they existed keep their digest.
_STORED_IF_SET: tuple[str, ...] = ("observation_noise", "unlearnable_positions", "trivial_positions",
                                    "consolidate_min_pushes", "hidden_size", "floor")
_CKPT_KIND, _RESULT_KIND = "curio.curiosity_loop_checkpoint", "curio.curiosity_loop_result"

# Upper bounds of the sizes (far above any real run; beyond them a run would only exhaust memory or time).
_UPPER_BOUNDS: dict[str, int] = {"seeds": 10_000, "d0_size": 10**6, "iterations": 10**6, "test_size": 10**6,
                                 "curve_every": 10**6, "bootstrap_resamples": MAX_RESAMPLES, "n_candidates": MAX_CANDIDATES,
                                 "updates_per_push": 10**4, "batch_size": 10**5, "checkpoint_every": 10**6,
                                 "offline_max_epochs": 10**6, "kappa": 10**6}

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
            e.g. tune with ``seed_offset=100`` and report with the default 0. It also picks
            the held-out set (seed ``999 + seed_offset``), so tuning never sees the reported one.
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
        methods: loops to run, any subset of ``active`` (IAC, the paper's), ``riac``
            (R-IAC-style), ``error_max`` (error maximisation), ``random_regions`` (uniform
            random commands with IAC's partition), ``random`` (uniform, one model) and
            ``active_own`` (IAC whose new regions start from their own samples' errors,
            ``IAC(histories="own")``, instead of copies of the parent's) and ``active_spread``
            (IAC whose greedy choice is the candidate of the chosen region farthest from its
            pushes, ``IAC(pick="spread")``) and ``active_own_spread`` (both) and
            ``active_own_spread_young`` (both, and a region of at most tau samples reads its progress
            with the delay halved, ``IAC(young="halved")``, instead of 0) and ``active_esplit`` and
            ``active_own_spread_esplit`` (``active`` and ``active_own_spread`` whose criterion Γ divides
            the prediction errors, ``IAC(split="errors")``) and ``active_own_spread_floor`` and
            ``active_own_spread_esplit_floor`` (those two whose greedy choice counts progress at or below
            1 % of the mean error, and negative progress, as 0, ``IAC(floor=0.01)``) and
            ``random_regions_esplit`` (``random_regions`` with the partition of ``split="errors"``) and
            ``active_own_spread_esplit_floor_rel`` (``active_own_spread_esplit_floor`` ranking the progress
            that clears the floor by the fraction by which the error fell, ``IAC(progress="relative")``) and
            ``active_own_spread_esplit_floor_std`` (ranking it in units of the spread of the errors it is
            read from, ``IAC(progress="standardized")``) and ``active_esplit_floor`` (the paper's IAC with
            the errors' partition and the floor, ``IAC(split="errors", floor=0.01)``) and
            ``active_spread_esplit_floor`` (the same with the spread choice) and,
            outside the
            paper's scenario, ``oracle`` (told the sectors: its greedy pushes are random ones of
            the learnable sector, :class:`~curio.intrinsic.OracleInterest`; the bound of what
            choosing where to push can gain with this epsilon, not curiosity); all on the same
            seeds, D_0s and held-out set.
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
        updates_per_push: gradient updates of a region's model per push (at most 10**4).
        batch_size: pushes per update (the new one plus replayed ones; at most 10**5).
        error_timing: record errors before or after the update (before/after).
        lr: learning rate of the region models (Adam).
        replay_d0: region models also replay the D_0 pushes that lie in their region.
        consolidate_epochs: after the loop, train each region model this many
            epochs on all the pushes of its region, D_0's included with
            ``replay_d0`` (beyond the paper; the same pass for every method:
            the one-model baseline trains on D_0 plus its D_1). 0: none. The
            default, 150 epochs at lr 0.03 and decay 0.99 with
            ``consolidate_min_pushes`` 32, was tuned on seeds 100-105
            (``scripts/tune_consolidation.py``): it lowers the active machine's
            error on D_0 u D_1 by 15 % and its held-out error a little (5 of 6
            seeds). Without the minimum it raised the held-out error.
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
    """

    out: str = "runs/curiosity"
    seeds: int = 3
    seed_offset: int = 0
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

    def __post_init__(self) -> None:
        def fail(name: str, what: str) -> ValueError:
            return ValueError(f"CuriosityConfig.{name} must be {what}, got {getattr(self, name)!r}")

        if not isinstance(self.out, (str, os.PathLike)) or not str(self.out):
            raise fail("out", "a folder path")
        if isinstance(self.methods, str) or not isinstance(self.methods, (tuple, list)):
            raise fail("methods", f"a non-empty subset of {list(ALL_METHODS)}")
        bad = [m for m in self.methods if m not in ALL_METHODS]
        if bad or not self.methods or len(set(self.methods)) != len(self.methods):
            raise ValueError(f"CuriosityConfig.methods must be a non-empty subset of {list(ALL_METHODS)} without "
                             f"repeats, got {list(self.methods)}")
        if not isinstance(self.scenario, str) or self.scenario not in SCENARIOS:
            raise fail("scenario", f"one of {list(SCENARIOS)}")
        if "oracle" in self.methods and self.scenario == "paper":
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
        if not is_int(self.seed_offset) or not 0 <= self.seed_offset <= 10**6:
            raise fail("seed_offset", "an int in [0, 1000000]")
        if (isinstance(self.budgets, str) or not isinstance(self.budgets, (tuple, list)) or not self.budgets
                or not all(is_int(b) and b >= 1 for b in self.budgets) or len(set(self.budgets)) != len(self.budgets)):
            raise fail("budgets", "a non-empty list of distinct ints >= 1")
        self.budgets = tuple(sorted(self.budgets))
        for name in ("seeds", "d0_size", "iterations", "test_size", "checkpoint_every", "kappa", "n_candidates",
                     "updates_per_push", "batch_size", "offline_max_epochs", "curve_every", "bootstrap_resamples"):
            v = getattr(self, name)
            if not is_int(v) or v < 1:
                raise ValueError(f"CuriosityConfig.{name} must be a positive int, got {v!r}")
            if name in _UPPER_BOUNDS and v > _UPPER_BOUNDS[name]:
                low = {"kappa": 2, "d0_size": 4}.get(name, 1)
                raise ValueError(f"CuriosityConfig.{name} must be an int in [{low}, {_UPPER_BOUNDS[name]}], got {v!r}")
        if self.d0_size < 4:
            raise ValueError(f"CuriosityConfig.d0_size must be >= 4 (a tenth is held out for early stopping), got {self.d0_size}")
        try:
            torch.device(self.device)
        except (RuntimeError, TypeError) as err:
            raise ValueError(f"CuriosityConfig.device must be a device string like 'cpu' or 'cuda', got {self.device!r}") from err
        if self.kappa < 2:
            raise fail("kappa", "an int >= 2")
        if not is_int(self.consolidate_epochs) or self.consolidate_epochs < 0:
            raise fail("consolidate_epochs", "an int >= 0")
        if not is_finite_number(self.epsilon) or not 0.0 <= self.epsilon <= 1.0:
            raise fail("epsilon", "a number in [0, 1]")
        if self.floor is not None:
            if not is_finite_number(self.floor) or not 0.0 <= self.floor <= 1.0:
                raise fail("floor", "None or a number in [0, 1]")
            if not any(m in FLOOR_METHODS for m in self.methods):
                raise fail("floor", f"None when no method has a floor (those are {list(FLOOR_METHODS)})")
            self.floor = float(self.floor)
        if not is_finite_number(self.lr) or self.lr <= 0:
            raise fail("lr", "a finite number > 0")
        if self.consolidate_lr is not None and (not is_finite_number(self.consolidate_lr) or self.consolidate_lr <= 0):
            raise fail("consolidate_lr", "None or a finite number > 0")
        if self.consolidate_lr_decay is not None and (not is_finite_number(self.consolidate_lr_decay) or not 0 < self.consolidate_lr_decay <= 1):
            raise fail("consolidate_lr_decay", "None or a number in (0, 1]")
        if not is_finite_number(self.consolidate_holdout) or not 0.0 <= self.consolidate_holdout < 1.0:
            raise fail("consolidate_holdout", "a number in [0, 1)")
        if self.consolidate_min_pushes is not None and (not is_int(self.consolidate_min_pushes) or self.consolidate_min_pushes < 1):
            raise fail("consolidate_min_pushes", "None or an int >= 1")
        if self.error_timing not in ("before", "after"):
            raise fail("error_timing", "'before' or 'after'")
        for name in ("replay_d0", "progress"):
            if not isinstance(getattr(self, name), bool):
                raise fail(name, "a bool")
        if self.workers is not None and (not is_int(self.workers) or self.workers < 1):
            raise fail("workers", "None (all cores) or an int >= 1")
        if self.offline is not None and (not isinstance(self.offline, str) or not self.offline):
            raise fail("offline", "None or the path of a world-model checkpoint")
        if self.hidden_size is not None:
            if not is_int(self.hidden_size) or not 1 <= self.hidden_size <= 1024:
                raise fail("hidden_size", "None (the world model's 10) or an int in [1, 1024]")
            if self.offline is not None:
                raise fail("hidden_size", "None when offline is given (the checkpoint has its own size)")
        try:
            self.d0_positions = tuple(int(p) for p in check_start_positions(self.d0_positions))
        except ValueError as e:
            raise ValueError(f"CuriosityConfig.d0_positions: {e}") from None
        if len(self.d0_positions) != len(set(self.d0_positions)):
            raise fail("d0_positions", "distinct start positions")
        self.methods = tuple(self.methods)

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
        greedy = method in (*IAC_FAMILY, "riac", "error_max", "oracle")
        return LearnerOptions(
            kappa=self.kappa, epsilon=self.epsilon if greedy else 1.0, n_candidates=self.n_candidates,
            split=method != "random", updates_per_push=self.updates_per_push, batch_size=self.batch_size,
            error_timing=self.error_timing,  # type: ignore[arg-type]
            replay_prior=self.replay_d0, consolidate_epochs=self.consolidate_epochs,
            consolidate_lr=self.consolidate_lr, consolidate_lr_decay=self.consolidate_lr_decay,
            consolidate_holdout=self.consolidate_holdout, consolidate_min_pushes=self.consolidate_min_pushes or 1,
        )


def _read_run(out: Path) -> dict[str, Any] | None:
    """The run description in ``out/config.json`` if curio wrote it, else None."""
    return read_json_marker(out / "config.json", RUN_FORMAT)


def load_config(out: str | os.PathLike) -> CuriosityConfig:
    """The config saved in an experiment folder (for ``--resume``), with ``out`` set to that folder.

    The folder may have been moved or copied: the config never names it.

    Raises:
        FileNotFoundError: ``out`` is not a folder, or holds no config.json.
        ValueError: config.json is not a curiosity run's, or a setting in it is malformed (named), or something in
            the folder is a symlink (:func:`curio._io.check_closed`).
    """
    if not isinstance(out, (str, os.PathLike)):
        raise TypeError(f"out must be a folder path, got {type(out).__name__}")
    path = Path(out) / "config.json"
    if not Path(out).is_dir():
        raise FileNotFoundError(f"the run folder {str(out)!r} does not exist (config.json missing)")
    if not path.is_file():
        raise FileNotFoundError(f"{str(out)!r} holds no curiosity run (config.json missing)")
    check_closed(out, what="run folder")
    d = _read_run(Path(out))
    if d is None:
        raise ValueError(f"{str(path)!r} is not the config of a curio curiosity run (format {RUN_FORMAT!r})")
    if d.get("format_version") != _RUN_VERSION or not isinstance(d.get("config"), dict):
        raise ValueError(f"{str(path)!r} has format_version {d.get('format_version')!r}; this curio reads {_RUN_VERSION}")
    stored = d["config"]
    fields = {f.name for f in dataclasses.fields(CuriosityConfig)} - set(RESUME_FREE)
    # Settings stored only when set (CuriosityConfig.stored): absent means None.
    unknown, missing = sorted(set(stored) - fields), sorted(fields - set(stored) - set(_STORED_IF_SET))
    if unknown or missing:
        raise ValueError(f"{str(path)!r} is corrupt: unknown settings {unknown}, missing settings {missing}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in stored.items()}
    try:
        return CuriosityConfig(**values, out=str(out))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{str(path)!r} holds a bad setting: {e}") from None


def load_loop_result(out: str | os.PathLike, method: str, seed: int) -> dict[str, Any]:
    """A finished loop of an experiment folder, checked to be that run's (never unpickled).

    For analyses beyond the files the experiment writes: where each push went
    (``"history"``: one dict a push, with its ``position``, ``theta_deg``,
    ``region`` and whether it was ``random``), the learning curve's error on
    every held-out push (``"curve"``: ``pushes`` [K] and ``heldout_sse``
    [K, N_test], in the order of ``out/heldout``) and the pushes themselves.
    The keys are :func:`run_loop`'s.

    Args:
        out: the experiment folder (``CuriosityConfig.out``; moved or copied folders work).
        method: one of the run's methods.
        seed: one of the run's seeds.

    Raises:
        FileNotFoundError: no experiment at ``out``, or that loop has not finished.
        ValueError: ``method`` or ``seed`` is not the run's, or the file is not that loop's or is corrupt.

    Examples:
        >>> load_loop_result("no/such/run", "active", 0)
        Traceback (most recent call last):
        ...
        FileNotFoundError: the run folder 'no/such/run' does not exist (config.json missing)
    """
    return _load_loop(out, method, seed).result


class _LoadedLoop(NamedTuple):
    """One finished loop of a run, read by :func:`_load_loop`."""

    cfg: CuriosityConfig  # the run's config
    model: LSTMWorldModel  # the seed's offline model
    test: TensorDictBase  # the run's held-out set
    result: dict[str, Any]  # the loop (load_loop_result's dict)
    learner: RegionLearner  # its learner restored, on a copy of the offline model
    d0: TensorDictBase | None  # the seed's D_0, replayed by the learner as in the loop (with_d0), else None


def _load_loop(out: str | os.PathLike, method: str, seed: int, cfg: CuriosityConfig | None = None, *,
               with_d0: bool = False) -> _LoadedLoop:
    """One loop of a run, each part read once and checked to be that run's (:func:`load_loop_result`'s errors).

    Restoring the learner is the check that the file's learner entry loads; with ``with_d0`` the seed's D_0 is read
    too and the learner replays it (see :func:`restore_learner`), for a learner that goes on learning."""
    cfg = load_config(out) if cfg is None else cfg
    check_closed(out, what="run folder")  # nothing below it is a link (read through one, a result could be another run's)
    if method not in cfg.methods:
        raise ValueError(f"method must be one of the run's methods {list(cfg.methods)}, got {method!r}")
    if not is_int(seed) or seed not in cfg.seed_list:
        raise ValueError(f"seed must be one of the run's seeds {cfg.seed_list}, got {seed!r}")
    folder = Path(out) / f"seed_{seed}"
    path = folder / method / "result.pt"
    if not path.is_file():
        raise FileNotFoundError(f"the {method} loop of seed {seed} has not finished in out={str(out)!r} ({path} missing; "
                                f"finish it with curiosity_collect.py --resume {str(out)!r})")
    model = load_checkpoint(folder / "offline.pt")
    test = load_dataset(Path(out) / "heldout")
    owner = {"run": cfg.digest(), "method": method, "seed": seed, "model": _model_digest(model),
             "test": int(test.batch_size[0])}
    result = _read_loop_file(path, _RESULT_KIND, owner, cfg)
    d0 = load_dataset(folder / "d0") if with_d0 else None
    try:  # the learner state must load (it is what the figures and consumers restore)
        learner = restore_learner(copy.deepcopy(model), cfg, method, result["learner"], prior=d0)
    except ValueError as e:
        raise ValueError(f"{str(path)!r} is corrupt: its learner entry does not load ({e})") from None
    return _LoadedLoop(cfg, model, test, result, learner, d0)


def _check_run_methods(cfg: CuriosityConfig, methods: Sequence[str]) -> list[str]:
    """``methods`` as a list if it is a non-empty list of the run's methods; else a ValueError naming them."""
    if isinstance(methods, str) or not methods or any(m not in cfg.methods for m in methods):
        raise ValueError(f"methods must be some of the run's methods {list(cfg.methods)}, got {methods!r}")
    return list(methods)


def _require_finished(out: Path, cfg: CuriosityConfig, methods: Sequence[str]) -> None:
    """Raise FileNotFoundError before any work if a loop of ``methods`` on the run's seeds has not finished."""
    for m in methods:
        for s in cfg.seed_list:
            if not (out / f"seed_{s}" / m / "result.pt").is_file():
                raise FileNotFoundError(f"{str(out / f'seed_{s}' / m)!r} holds no finished loop: finish the run first")


def _map_jobs(fn: Any, jobs: list, *, engine: Engine | None, workers: int | None, progress: bool, desc: str) -> list:
    """``fn`` of every job on ``engine`` (default: a local pool of ``workers`` processes, closed after), results in
    the jobs' order, with a progress bar."""
    runner = engine or make_engine("local", workers=workers)
    results: list[Any] = [None] * len(jobs)
    bar = tqdm(total=len(jobs), desc=desc, unit="loop", disable=not progress)
    try:
        for i, result in runner.map_unordered(fn, jobs):
            results[i] = result
            bar.update(1)
    finally:
        bar.close()
        if engine is None:
            runner.close()
    return results


# ---------------------------------------------------------------------------- data and offline machine
def _dataset(path: Path, n: int, seed: int, positions: Sequence[int] | None, progress: bool, workers: int | None,
             scenario: Any = None, engine: Engine | None = None) -> TensorDictBase:
    """The run's dataset at ``path``: collected (on ``engine``, default this process), or loaded if it is there and is
    the one this run collects."""
    scenario = check_scenario(scenario)
    if not os.path.lexists(path):
        return collect_dataset(n, seed=seed, out=path, start_positions=positions, progress=progress, num_workers=workers,
                               scenario=scenario, engine=engine)
    meta = load_dataset_metadata(path)
    want = {"n": n, "seed": seed, "start_positions": list(check_start_positions(positions)),
            "scenario": None if scenario.is_paper else json.loads(json.dumps(scenario.to_dict()))}
    got = {k: meta.get(k) for k in want}
    if got != want or SceneSpec.from_dict(meta["scene"]) != SceneSpec():
        raise ValueError(f"{str(path)!r} is not this run's dataset: it holds {got} (or another scene), this run needs "
                         f"{want}; it was not written by this run, so it is not reused (remove it, or start the run "
                         "in another folder)")
    return load_dataset(path)


def _dataset_digest(path: Path) -> str:
    entries = load_dataset_metadata(path)["entries"]
    return hashlib.sha256(json.dumps({k: v["sha256"] for k, v in sorted(entries.items())}).encode()).hexdigest()


def _model_digest(model: LSTMWorldModel) -> str:
    """SHA-256 of a model's state (names, dtypes, shapes and bytes)."""
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        t = v.detach().cpu().contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _offline_models(cfg: CuriosityConfig, d0s: Sequence[TensorDictBase], out: Path,
                    seeds: Sequence[int] | None = None) -> list[LSTMWorldModel]:
    """The offline machine of every seed, trained on its D_0 as one batched (stacked) computation.

    A tenth of each D_0 is held out for Algorithm 1's early stopping. Models
    already saved (``seed_k/offline.pt``) are loaded instead; ``cfg.offline``
    replaces the training by a given checkpoint.
    """
    seeds = list(range(len(d0s))) if seeds is None else list(seeds)
    paths = [out / f"seed_{s}" / "offline.pt" for s in seeds]
    owners = [{"seed": s, "d0_size": int(d.batch_size[0]), "run": cfg.digest(),
               "d0": _dataset_digest(out / f"seed_{s}" / "d0")} for s, d in zip(seeds, d0s)]
    if all(p.exists() for p in paths):
        models = []
        for p, owner in zip(paths, owners):
            model, extra = load_checkpoint(p, return_extra=True)
            if extra != owner:
                raise ValueError(f"{str(p)!r} is not this run's offline model (it was trained for another run, seed or "
                                 "D_0), so it is not reused; remove it, or start the run in another folder")
            models.append(model.to(cfg.device))
        return models
    if cfg.offline is not None:
        models = [load_checkpoint(cfg.offline).to(cfg.device) for _ in d0s]
    else:
        g = torch.Generator().manual_seed(10_000)
        n = min(int(d.batch_size[0]) for d in d0s)
        n_test = max(1, n // 10)
        perms = [torch.randperm(n, generator=g) for _ in d0s]
        train = torch.stack([d[:n][p[n_test:]] for d, p in zip(d0s, perms)])
        test = torch.stack([d[:n][p[:n_test]] for d, p in zip(d0s, perms)])
        config = make_train_config("default", max_epochs=cfg.offline_max_epochs, hidden_size=cfg.hidden_size)
        stack = make_world_model(config, num_models=len(d0s), generator=g, device=cfg.device)
        fit(stack, train, test, config, generator=g, progress=cfg.progress)
        models = [stack.member(k) for k in range(len(d0s))]
    for model, path, owner in zip(models, paths, owners):
        save_checkpoint(model, path, extra=owner)
    return models


# ---------------------------------------------------------------------------- one loop
def _rng_state(rng: np.random.RandomState) -> dict[str, Any]:
    """A ``RandomState``'s state as tensors and numbers (for a checkpoint: no pickle)."""
    name, key, pos, has_gauss, cached = rng.get_state()
    return {"name": name, "key": torch.from_numpy(key.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached)}


def _set_rng_state(rng: np.random.RandomState, state: Any, path: Path) -> None:
    try:
        key = state["key"]
        if not isinstance(key, torch.Tensor) or key.shape != (624,) or state["name"] != "MT19937":
            raise ValueError("not an MT19937 key of 624 words")
        rng.set_state((state["name"], key.numpy().astype(np.uint32), int(state["pos"]), int(state["has_gauss"]),
                       float(state["cached_gaussian"])))
    except (ValueError, TypeError, KeyError) as e:
        raise ValueError(f"{str(path)!r} is corrupt: its environment generator state does not load ({e})") from None


def push_positions(pushes: TensorDictBase) -> list[int]:
    """The start position of each push [N, T] (decoded from its first action; all 18 positions allowed)."""
    return [int(action_to_command(a, None)[0]) for a in pushes["action"][:, 0].numpy()]


def _score(learner: RegionLearner, test: TensorDictBase | None) -> torch.Tensor:
    """The learner's ensemble's error on each held-out push [N_test] (empty without a held-out set)."""
    if test is None:
        return torch.zeros(0)
    return learner.ensemble().sequence_errors(test).detach().to("cpu", torch.float64)


def _loop_env_seed(cfg: CuriosityConfig, method: str, seed: int) -> int | None:
    """The seed of a loop's environment: its scenario's draws (None in the paper's scenario, which draws nothing)."""
    return None if cfg.scenario == "paper" else 7_000_000 + 1000 * seed + ALL_METHODS.index(method)


def _uniform_pushes(learner: RegionLearner, scenario: Any, rng: np.random.RandomState, done: int, total: int,
                    chunk: int) -> Iterator[TensorDictBase]:
    """The pushes ``done + 1 .. total`` of a loop whose commands do not depend on its pushes (uniform choice).

    Each run of pushes up to the next multiple of ``chunk`` (the checkpoints)
    is drawn ahead (:meth:`RegionLearner.next_commands`), perturbed by the
    scenario from ``rng`` in push order and simulated at once on the batch
    path, which gives the TorchRL environment's trajectories bit for bit: the
    same pushes as a ``Collector`` would make, without its per-step cost.
    """
    with PushSimulator() as sim:
        while done < total:
            n = min(chunk - done % chunk, total - done)
            actions = torch.stack([learner.space.action(c) for c in learner.next_commands(n)])
            batch = sim.rollout(actions, perturbations=sim.perturbations(actions, scenario, rng))
            for push in batch.unbind(0):
                yield push
            done += n


@torch_threads(1)  # one thread per loop (the loops run side by side), the caller's count restored after
def run_loop(
    model: LSTMWorldModel,
    cfg: CuriosityConfig,
    method: str,
    seed: int,
    folder: str | os.PathLike,
    *,
    d0: TensorDictBase | None = None,
    test: TensorDictBase | None = None,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Run (or resume) one loop of ``cfg.iterations`` pushes of a method.

    The learner's state, the environment's generator (the scenario's draws)
    and the pushes so far are checkpointed to ``folder/checkpoint.pt`` every
    ``cfg.checkpoint_every`` pushes; a call on a folder with a checkpoint
    continues from it (and logs so, at INFO, on the ``curio`` logger). At
    every point of :meth:`CuriosityConfig.curve_points` the machine (the learner's ensemble) is scored on ``test``: the learning
    curve. After the last push, :meth:`RegionLearner.consolidate` trains each
    region model on its region's pushes for ``cfg.consolidate_epochs`` epochs
    (a kill during it resumes from the last checkpoint, to the same result).
    The finished loop is saved to ``folder/result.pt`` (and returned from
    there on later calls).

    Args:
        model: the offline machine M_0.
        cfg: the experiment settings.
        method: one of :data:`ALL_METHODS`.
        seed: the loop's seed.
        folder: where its checkpoint and result go.
        d0: the offline data, replayed by the region models if ``cfg.replay_d0``.
        test: the held-out pushes of the learning curve (None: no curve).
        stop_after: stop (raise ``KeyboardInterrupt``) once this many pushes
            are done, as a kill would, without a final checkpoint (for tests).

    Returns:
        ``{"pushes": TensorDict [I, T], "learner": state_dict, "history": [...],
        "models_before_consolidation": {region: state_dict},
        "consolidation": {region: {"n", "before", "after", "best_epoch"}}, "consolidation_seconds": float,
        "curve": {"pushes": int64 [K], "heldout_sse": float64 [K, N_test]}}`` (the curve's
        errors before the consolidation; the consolidated machine's are the experiment's).
    """
    if method not in ALL_METHODS:
        raise ValueError(f"method must be one of {list(ALL_METHODS)}, got {method!r}")
    if not isinstance(model, LSTMWorldModel):
        raise TypeError(f"model must be an LSTMWorldModel, got {type(model).__name__}")
    if not isinstance(cfg, CuriosityConfig):
        raise TypeError(f"cfg must be a CuriosityConfig, got {type(cfg).__name__}")
    if not is_int(seed) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if stop_after is not None and (not is_int(stop_after) or stop_after < 1):
        raise ValueError(f"stop_after must be None or an int >= 1, got {stop_after!r}")
    if test is not None and (not isinstance(test, TensorDictBase) or test.batch_dims != 2):
        raise ValueError(f"test must be None or held-out pushes [N, T], got {type(test).__name__}")
    folder = Path(folder)
    result_path, ckpt_path = folder / "result.pt", folder / "checkpoint.pt"
    owner = {"run": cfg.digest(), "method": method, "seed": seed, "model": _model_digest(model),
             "test": None if test is None else int(test.batch_size[0])}
    if result_path.exists():
        return _read_loop_file(result_path, _RESULT_KIND, owner, cfg)
    space = PushCommandSpace()
    model = model.to(cfg.device)
    learner = RegionLearner(model, space, cfg.learner_options(method), make_train_config("default", lr=cfg.lr),
                            prior=d0, seed=1000 * seed + ALL_METHODS.index(method), interest=interest_factory(method, cfg.scenario_spec(), cfg.floor))
    pushes: list[TensorDictBase] = []
    env_seed = _loop_env_seed(cfg, method, seed)
    # Uniform choice (the random baselines) draws its commands ahead and runs them on the batch path; the
    # interest-driven loops choose each push after the last, through a Collector driving the TorchRL env.
    batched = learner.iac.stateless_choice
    env = None
    if batched:
        rng = np.random.RandomState(0 if env_seed is None else env_seed)  # the env task's generator, as make_push_env seeds it
    else:
        env = make_push_env() if env_seed is None else make_push_env(scenario=cfg.scenario_spec(), seed=env_seed)
        rng = push_task_of(env).random
    points = cfg.curve_points()
    curve_at: list[int] = []
    curve: list[torch.Tensor] = []
    if ckpt_path.exists():
        ckpt = _read_loop_file(ckpt_path, _CKPT_KIND, owner, cfg)
        try:
            learner.load_state_dict(ckpt["learner"])
        except (ValueError, TypeError, KeyError, RuntimeError, AttributeError) as e:
            raise ValueError(f"{str(ckpt_path)!r} is corrupt: its learner state does not load ({type(e).__name__}: {e})") from None
        pushes = list(ckpt["pushes"].unbind(0))
        _set_rng_state(rng, ckpt["env_rng"], ckpt_path)
        curve_at, curve = ckpt["curve"]["pushes"].tolist(), list(ckpt["curve"]["heldout_sse"].unbind(0))
        if test is not None and curve_at != [p for p in points if p <= len(pushes)]:
            raise ValueError(f"{str(ckpt_path)!r} is corrupt: its curve points {curve_at} do not fit its {len(pushes)} pushes")
        log.info("%s seed %d resumes from checkpoint %s at %d of %d pushes", method, seed, ckpt_path, len(pushes),
                 cfg.iterations)
    elif test is not None:
        curve_at, curve = [0], [_score(learner, test)]

    def curve_state() -> dict[str, torch.Tensor]:
        n_test = 0 if test is None else int(test.batch_size[0])
        return {"pushes": torch.tensor(curve_at, dtype=torch.int64),
                "heldout_sse": torch.stack(curve) if curve else torch.zeros(0, n_test, dtype=torch.float64)}

    remaining = cfg.iterations - len(pushes)
    if remaining > 0:
        collector = None
        if batched:
            stream = _uniform_pushes(learner, cfg.scenario_spec(), rng, len(pushes), cfg.iterations,
                                     cfg.checkpoint_every)
        else:
            collector = Collector(env, CuriosityPolicy(learner), frames_per_batch=EPISODE_STEPS,
                                  total_frames=EPISODE_STEPS * remaining)
            stream = (batch.reshape(-1).exclude("collector") for batch in collector)
        bar = tqdm(total=cfg.iterations, initial=len(pushes), desc=f"{method} seed {seed}", unit="push",
                   disable=not cfg.progress, leave=False)
        try:
            for push in stream:
                learner.observe(push)
                pushes.append(push.clone())
                bar.update(1)
                done = len(pushes)
                if test is not None and done in points:
                    curve_at.append(done)
                    curve.append(_score(learner, test))
                if done % cfg.checkpoint_every == 0 and done < cfg.iterations:
                    save_tensors(ckpt_path, {"owner": owner, "learner": learner.state_dict(), "pushes": torch.stack(pushes),
                                             "env_rng": _rng_state(rng), "curve": curve_state()}, kind=_CKPT_KIND)
                if stop_after is not None and done >= stop_after:
                    raise KeyboardInterrupt(f"stopped after {done} pushes")
        finally:
            bar.close()
            if collector is not None:
                collector.shutdown()
            else:
                stream.close()
    before = {k: copy.deepcopy(m.state_dict()) for k, m in learner.models.items()}
    start = time.perf_counter()
    consolidation = learner.consolidate()
    result = {"pushes": torch.stack(pushes), "learner": learner.state_dict(), "history": learner.history,
              "models_before_consolidation": before, "consolidation": consolidation,
              "consolidation_seconds": time.perf_counter() - start, "curve": curve_state()}
    save_tensors(result_path, {"owner": owner, **result}, kind=_RESULT_KIND)
    ckpt_path.unlink(missing_ok=True)
    return result


def _read_loop_file(path: Path, kind: str, owner: dict[str, Any], cfg: CuriosityConfig) -> dict[str, Any]:
    """A loop's checkpoint or result, checked to be this loop's and well-formed (no pickle is ever read)."""
    try:
        state = load_tensors(path, kind=kind, finite=True)
    except ValueError as e:
        raise ValueError(f"cannot resume from {str(path)!r}: {e}") from None
    keys = {"owner", "learner", "pushes", "curve"} | ({"history", "models_before_consolidation", "consolidation",
                                                       "consolidation_seconds"} if kind == _RESULT_KIND else {"env_rng"})
    if not isinstance(state, dict) or set(state) != keys:
        raise ValueError(f"{str(path)!r} is corrupt: it holds {sorted(map(str, state)) if isinstance(state, dict) else type(state).__name__}")
    if state["owner"] != owner:
        raise ValueError(f"{str(path)!r} was written by another run (its settings, method, seed or offline model "
                         "differ), so it is not reused; remove it, or start the run in another folder")
    pushes = state["pushes"]
    if (not isinstance(pushes, TensorDictBase) or pushes.batch_dims != 2 or pushes.batch_size[1] != EPISODE_STEPS
            or not 1 <= pushes.batch_size[0] <= cfg.iterations):
        raise ValueError(f"{str(path)!r} is corrupt: its pushes are not [k <= {cfg.iterations}, {EPISODE_STEPS}]")
    if kind == _RESULT_KIND and pushes.batch_size[0] != cfg.iterations:
        raise ValueError(f"{str(path)!r} is corrupt: a finished loop holds {cfg.iterations} pushes, not {pushes.batch_size[0]}")
    if not isinstance(state["learner"], dict):
        raise ValueError(f"{str(path)!r} is corrupt: its learner state is not a dict")
    curve = state["curve"]
    n_test = owner["test"] or 0
    if (not isinstance(curve, dict) or set(curve) != {"pushes", "heldout_sse"}
            or not all(isinstance(v, torch.Tensor) for v in curve.values())
            or curve["pushes"].dtype != torch.int64 or curve["pushes"].ndim != 1
            or tuple(curve["heldout_sse"].shape) != (len(curve["pushes"]), n_test)
            or not bool(torch.isfinite(curve["heldout_sse"]).all())):
        raise ValueError(f"{str(path)!r} is corrupt: its curve is not {{pushes [K], heldout_sse [K, {n_test}]}} of finite errors")
    if kind == _RESULT_KIND and owner["test"] is not None and curve["pushes"].tolist() != cfg.curve_points():
        raise ValueError(f"{str(path)!r} is corrupt: its curve points are not {cfg.curve_points()}")
    _check_loop_content(path, state, kind)
    del state["owner"]
    return state


_PUSH_KEYS: tuple = ("action", *OBSERVATION_KEYS, *(("next", k) for k in OBSERVATION_KEYS))


def _check_loop_content(path: Path, state: dict[str, Any], kind: str) -> None:
    """What a loop file holds (beyond whose it is): the types, dtypes, shapes and values of its entries, each refused by
    name (a ValueError naming ``path`` and the entry)."""
    def corrupt(entry: str, what: str) -> ValueError:
        return ValueError(f"{str(path)!r} is corrupt: its {entry} must be {what}")

    sse = state["curve"]["heldout_sse"]
    if sse.dtype not in (torch.float32, torch.float64):
        raise corrupt("curve's heldout_sse", f"float64 (or float32) errors, not {sse.dtype}")
    if sse.numel() and not bool((sse >= 0).all()):
        raise corrupt("curve's heldout_sse", "errors >= 0 (a sum of squares)")
    pushes = state["pushes"]
    keys = set(pushes.keys(include_nested=True, leaves_only=True))
    missing = [k for k in _PUSH_KEYS if k not in keys]
    if missing:
        raise corrupt("pushes", f"a TensorDict [k, {EPISODE_STEPS}] with the push keys {list(_PUSH_KEYS)}; "
                      f"{missing} are missing")
    for k in _PUSH_KEYS:
        v = pushes.get(k)
        if not isinstance(v, torch.Tensor) or not v.is_floating_point():
            raise corrupt(f"pushes' {k!r}", "a floating-point tensor")
        if not bool(torch.isfinite(v).all()):
            raise corrupt(f"pushes' {k!r}", "finite")
    if kind != _RESULT_KIND:
        return
    history = state["history"]
    if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
        raise corrupt("history", f"a list of dicts (one a push), not {type(history).__name__}")
    if len(history) != pushes.batch_size[0]:
        raise corrupt("history", f"one dict a push ({pushes.batch_size[0]}), not {len(history)}")
    for i, h in enumerate(history):
        if not (is_int(h.get("position")) and 1 <= h["position"] <= 18 and is_finite_number(h.get("theta_deg"))
                and isinstance(h.get("random"), bool) and isinstance(h.get("region"), int)):
            raise corrupt(f"history[{i}]", "a push's {position: 1..18, theta_deg, region, random}")
    before = state["models_before_consolidation"]
    if not isinstance(before, dict) or not all(
            isinstance(k, int) and isinstance(sd, dict) and all(isinstance(t, torch.Tensor) for t in sd.values())
            for k, sd in before.items()):
        raise corrupt("models_before_consolidation", "a dict {region: a model's state dict of tensors}")
    consolidation = state["consolidation"]
    if not isinstance(consolidation, dict) or not all(
            isinstance(k, int) and isinstance(r, dict) and {"n", "before", "after", "best_epoch"} <= set(r)
            and all(is_finite_number(r[x]) for x in ("n", "before", "after", "best_epoch"))
            for k, r in consolidation.items()):
        raise corrupt("consolidation", "a dict {region: {n, before, after, best_epoch}} of finite numbers")
    seconds = state["consolidation_seconds"]
    if not is_finite_number(seconds) or seconds < 0:
        raise corrupt("consolidation_seconds", f"a finite number >= 0, not {seconds!r}")


def _loop_job(args: tuple) -> tuple[str, int]:
    model_path, d0_path, test_path, cfg_dict, method, seed, folder = args
    torch.set_num_threads(1)
    cfg = CuriosityConfig(**cfg_dict)
    cfg.progress = False
    run_loop(load_checkpoint(model_path), cfg, method, seed, folder, d0=load_dataset(d0_path), test=load_dataset(test_path))
    return method, seed


def restore_learner(model: LSTMWorldModel, cfg: CuriosityConfig, method: str, state: dict, *,
                    prior: TensorDictBase | None = None) -> RegionLearner:
    """A :class:`RegionLearner` holding a loop's saved state (with the method's interest model).

    ``prior``: the pushes the learner replays beside its own (the seed's D_0, as in the loop), for a learner
    that goes on learning or consolidates; None (the default) for one that only predicts."""
    learner = RegionLearner(model.to(cfg.device), PushCommandSpace(), cfg.learner_options(method),
                            make_train_config("default", lr=cfg.lr), prior=prior, interest=interest_factory(method, cfg.scenario_spec(), cfg.floor))
    try:
        learner.load_state_dict(state)
    except (ValueError, TypeError, KeyError, RuntimeError, AttributeError) as e:
        raise ValueError(f"a saved {method} learner state does not load ({type(e).__name__}: {e})") from None
    return learner


# ---------------------------------------------------------------------------- the whole experiment
def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    t = torch.tensor(values, dtype=torch.float64)
    return float(t.mean()), float(t.std()) if len(values) > 1 else 0.0


def _start_run_folder(cfg: CuriosityConfig, resume: bool, overwrite: bool) -> Path:
    """Make ``cfg.out`` this run's folder: new, resumed, or (``overwrite``) a curio run replaced, safe against a kill."""
    out = check_closed(cfg.out, what="run folder")
    clean_leftovers(out)
    desc = {"format": RUN_FORMAT, "format_version": _RUN_VERSION, "curio_version": curio.__version__, "config": cfg.stored()}
    existing = _read_run(out) if out.is_dir() else None
    if resume:
        if existing is None:
            raise FileNotFoundError(f"no experiment to resume at out={str(out)!r} (config.json missing)")
        if existing.get("config") != json.loads(json.dumps(cfg.stored())):
            raise ValueError(f"out={str(out)!r} holds an experiment with another config than the one resumed")
        return out
    state = "finished" if (out / "table1.json").exists() else "unfinished"
    return fresh_dir(out, "config.json", desc, overwrite=overwrite, ours=lambda p: _read_run(p) is not None,
                     what="curiosity run",
                     hint=f"it is {state}: continue it with --resume {str(out)!r}, or replace it with --overwrite")


def _prepare_data(cfg: CuriosityConfig, out: Path, engine: Engine | None = None
                  ) -> tuple[dict[int, dict[str, TensorDictBase]], dict[int, LSTMWorldModel]]:
    """The held-out set, every seed's D_0 (collected on ``engine``, from the run's scenario) and offline model
    (trained here, stacked), in ``out``."""
    scenario = cfg.scenario_spec()
    seeds = cfg.seed_list
    data: dict[int, dict[str, TensorDictBase]] = {}
    # One held-out set for every seed and machine: uniformly random pushes over all 18 positions, from the scenario.
    test = _dataset(out / "heldout", cfg.test_size, 999 + cfg.seed_offset, None, cfg.progress, cfg.workers, scenario,
                    engine)
    for seed in seeds:
        d0 = _dataset(out / f"seed_{seed}" / "d0", cfg.d0_size, 100 + seed, cfg.d0_positions, cfg.progress, cfg.workers,
                      scenario, engine)
        data[seed] = {"d0": d0, "test": test}
    models = dict(zip(seeds, _offline_models(cfg, [data[s]["d0"] for s in seeds], out, seeds)))
    return data, models


def _check_device(device: str) -> None:
    """Refuse (ValueError naming ``CuriosityConfig.device``) a device this machine cannot run the models on."""
    d = torch.device(device)
    if d.type not in ("cpu", "cuda"):
        raise ValueError(f"CuriosityConfig.device must be 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"CuriosityConfig.device must be 'cpu' here: no CUDA device is available, got {device!r}")
        count = torch.cuda.device_count()
        if d.index is not None and not 0 <= d.index < count:
            raise ValueError(f"CuriosityConfig.device must be 'cpu', 'cuda' or 'cuda:N' with N in [0, {count - 1}] "
                             f"(the CUDA devices here), got {device!r}")


def _check_offline(path: str) -> None:
    """Refuse (naming ``CuriosityConfig.offline``) an offline checkpoint that is missing or not a curio world model's
    (read as :func:`_offline_models` reads it later: never unpickled)."""
    try:
        load_checkpoint(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"CuriosityConfig.offline must be a curio world-model checkpoint, got {path!r}: "
                                "no such file") from None
    except (ValueError, TypeError, OSError) as e:
        raise ValueError(f"CuriosityConfig.offline must be a curio world-model checkpoint, got {path!r}: {e}") from None


def _loop_engine(cfg: CuriosityConfig, jobs: int, engine: str | Engine | None = None, ray_address: str | None = None) -> Engine:
    """The engine that runs ``jobs`` loops: ``engine`` if it is one, Ray (``"ray"``, at ``ray_address``), else the
    local pool of ``cfg.workers`` processes (one process off the CPU)."""
    if isinstance(engine, Engine):
        return engine
    if engine not in (None, "local", "ray"):
        raise ValueError(f"engine must be None, 'local', 'ray' or a curio.Engine, got {engine!r}")
    if engine != "ray" and ray_address is not None:
        raise ValueError("ray_address is only for engine='ray'")
    if engine == "ray":
        try:
            return make_engine("ray", address=ray_address, workers=cfg.workers)
        except ImportError:
            raise
        except Exception as e:  # Ray's own errors (a bad address, an authentication or connection failure)
            raise ConnectionError(f"ray_address={ray_address!r}: cannot start or join Ray "
                                  f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from e
    on_cpu = torch.device(cfg.device).type == "cpu"
    return make_engine("local", workers=max(1, min(cfg.workers or os.cpu_count() or 1, jobs)) if on_cpu else 1)


def run_curiosity_experiment(cfg: CuriosityConfig, *, resume: bool = False, overwrite: bool = False,
                             engine: str | Engine | None = None, ray_address: str | None = None) -> dict[str, Any]:
    """Run (or resume) the whole experiment; writes ``table1.json`` and the figures to ``cfg.out``.

    Each (seed, method) loop is one job of the engine: the local process pool
    (default), or a Ray task (``engine="ray"``) that checkpoints to the run
    folder every ``cfg.checkpoint_every`` pushes and, when Ray reruns it after
    its worker or node died, resumes from there. On several nodes the run
    folder must be on a filesystem every node sees (the same path). D_0 and
    the held-out set are collected on the same engine; the offline models are
    trained here. The table does not depend on the engine.

    Args:
        cfg: the settings; ``cfg.out`` is the run folder.
        resume: continue the run in ``cfg.out`` (its config must equal ``cfg``'s, see :func:`load_config`).
        overwrite: replace a curio run already in ``cfg.out`` (never a folder curio did not write).
        engine: where the loops run: ``None``/``"local"`` (the process pool), ``"ray"`` or a
            :class:`curio.Engine` (used as it is and left open).
        ray_address: the cluster of ``engine="ray"`` (``None``: start a local Ray instance for this run).

    Raises:
        FileExistsError: ``cfg.out`` holds a run (without ``resume`` or ``overwrite``) or a foreign folder.
        FileNotFoundError: ``resume`` and no run in ``cfg.out``.
        ValueError: a file in the folder is not this run's, or is corrupt; ``cfg.device`` is not on this machine
            (meta, or CUDA where there is none or not that index); ``cfg.offline`` is not a curio checkpoint.
        FileNotFoundError: ``cfg.offline`` names no file (checked, like the device, before anything is written).
        ConnectionError: Ray cannot be started or joined at ``ray_address`` (before anything is written).
    """
    if not isinstance(cfg, CuriosityConfig):
        raise TypeError(f"cfg must be a CuriosityConfig, got {type(cfg).__name__}")
    if not isinstance(resume, bool) or not isinstance(overwrite, bool):
        raise TypeError(f"resume and overwrite must be bools, got {resume!r} and {overwrite!r}")
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    if not (engine is None or isinstance(engine, Engine) or engine in ("local", "ray")):
        raise ValueError(f"engine must be None, 'local', 'ray' or a curio.Engine, got {engine!r}")
    if ray_address is not None and (engine != "ray" or not isinstance(ray_address, str) or not ray_address):
        raise ValueError(f"ray_address must be a non-empty 'HOST:PORT' with engine='ray', got {ray_address!r} "
                         f"with engine={engine!r}")
    _check_device(cfg.device)
    out = Path(cfg.out)
    seeds = cfg.seed_list
    if cfg.offline is not None and not (resume and all((out / f"seed_{s}" / "offline.pt").is_file() for s in seeds)):
        _check_offline(cfg.offline)
    jobs = [(str(out / f"seed_{seed}" / "offline.pt"), str(out / f"seed_{seed}" / "d0"), str(out / "heldout"),
             dataclasses.asdict(cfg), method, seed, str(out / f"seed_{seed}" / method))
            for seed in seeds for method in cfg.methods]
    runner = _loop_engine(cfg, len(jobs), engine, ray_address)  # before the folder: a refused engine writes nothing
    try:
        out = _start_run_folder(cfg, resume, overwrite)
        record_machine(out, resumed=resume)
        data, models = _prepare_data(cfg, out, runner if runner.kind == "ray" else None)
        bar = tqdm(total=len(jobs), desc="loops", unit="loop", disable=not cfg.progress)
        start = time.perf_counter()
        for _ in runner.map_unordered(_loop_job, jobs):
            bar.update(1)
        bar.close()
        loops_seconds = time.perf_counter() - start
    finally:
        if runner is not engine:
            runner.close()

    per_seed: list[dict[str, Any]] = []
    learners: dict[tuple[str, int], RegionLearner] = {}
    results: dict[tuple[str, int], dict] = {}
    for seed in seeds:
        folder = out / f"seed_{seed}"
        d0, test = data[seed]["d0"], data[seed]["test"]
        row: dict[str, Any] = {"seed": seed}
        for method in cfg.methods:
            res = run_loop(models[seed], cfg, method, seed, folder / method, d0=d0, test=test)
            results[(method, seed)] = res
            learners[(method, seed)] = restore_learner(models[seed], cfg, method, res["learner"])
        d1 = results[("active", seed)]["pushes"] if "active" in cfg.methods else results[(cfg.methods[0], seed)]["pushes"]
        union = torch.cat([d0, d1], 0)
        row["offline"] = {"avg_sse": float(sequence_errors(models[seed], union).mean()),
                          "heldout_avg_sse": float(sequence_errors(models[seed], test).mean())}
        for method in cfg.methods:
            ens = learners[(method, seed)].ensemble()
            own = torch.cat([d0, results[(method, seed)]["pushes"]], 0)
            held = ens.sequence_errors(test).detach()  # its float32 mean is Table 1's number, as it always was
            row[method] = {"avg_sse": float(ens.sequence_errors(union).mean()),
                           "own_d0_d1_avg_sse": float(ens.sequence_errors(own).mean()),
                           "heldout_avg_sse": float(held.mean()),
                           "n_regions": len(ens.members)}
            results[(method, seed)]["heldout_final"] = held.double()
            before = results[(method, seed)].get("models_before_consolidation")
            if cfg.consolidate_epochs and before is not None:
                for k, sd in before.items():
                    ens.member(k).load_state_dict(sd)
                row[method]["before_consolidation"] = {"avg_sse": float(ens.sequence_errors(union).mean()),
                                                       "heldout_avg_sse": float(ens.sequence_errors(test).mean()),
                                                       "consolidation_seconds": results[(method, seed)].get("consolidation_seconds")}
        per_seed.append(row)

    table: dict[str, Any] = {}
    for name in ("offline", *cfg.methods):
        sse = [r[name]["avg_sse"] for r in per_seed]
        held = [r[name]["heldout_avg_sse"] for r in per_seed]
        mean, std = _mean_std(sse)
        hmean, hstd = _mean_std(held)
        table[name] = {"avg_sse": mean, "std": std, "heldout_avg_sse": hmean, "heldout_std": hstd, "per_seed": sse}
        if all("before_consolidation" in r[name] for r in per_seed):
            b = [r[name]["before_consolidation"] for r in per_seed]
            (bm, bs), (bhm, bhs) = _mean_std([x["avg_sse"] for x in b]), _mean_std([x["heldout_avg_sse"] for x in b])
            table[name]["before_consolidation"] = {"avg_sse": bm, "std": bs, "heldout_avg_sse": bhm, "heldout_std": bhs}
    table["config"] = {**cfg.stored(), "curio_version": curio.__version__, "seed_list": seeds,
                       "test_set": "D_0 u D_1 of the active run (Table 1); heldout: uniform pushes over all 18 positions",
                       "loops_seconds": loops_seconds}
    table["per_seed"] = per_seed
    atomic_write_text(out / "table1.json", json.dumps(table, indent=1))

    # Learning curves, sector shares and the paired statistics (curio.experiments._curves / _stats).
    scenario = cfg.scenario_spec()
    test = data[seeds[0]]["test"]
    test_sectors = [scenario.sector(p) for p in push_positions(test)]
    curves = learning_curves(cfg, {k: v for k, v in results.items()}, test_sectors, scenario)
    write_curves(curves, out)
    stats = paired_statistics(curves, cfg, table)
    write_statistics(stats, out)
    print(format_statistics(stats))

    write_figures(cfg, out, models, data, results, learners)
    print(format_table(table))
    return table


def format_table(table: dict[str, Any]) -> str:
    """Table 1 as text: Avg SSE on D_0 u D_1 and on the held-out set, mean +- std over seeds.

    Machines whose region models were consolidated also get a row with their
    numbers before the consolidation, and the active/offline ratio is the last line.
    """
    lines = [f"{'machine':<34}{'Avg SSE (D0 u D1)':>22}{'Avg SSE (held-out)':>22}"]
    paper = {"offline": "0.4251", "active": "0.2120"}

    def line(label: str, row: dict[str, Any], note: str = "") -> str:
        return (f"{label:<34}{row['avg_sse']:>14.5f} +- {row['std']:<7.5f}{row['heldout_avg_sse']:>13.5f} +- "
                f"{row['heldout_std']:<7.5f}{note}")

    for name, row in table.items():
        if name in ("config", "per_seed"):
            continue
        lines.append(line(name, row, f"  (paper: {paper[name]})" if name in paper else ""))
        if "before_consolidation" in row:
            lines.append(line(f"  {name}, not consolidated", row["before_consolidation"]))
    if "offline" in table:
        for name in (m for m in IAC_FAMILY if m in table):
            ratio = table[name]["avg_sse"] / table["offline"]["avg_sse"]
            lines.append(f"{name} / offline on D0 u D1: {ratio:.3f} ({'paper' if name == 'active' else 'the paper, IAC'}: 0.499)")
    return "\n".join(lines)
