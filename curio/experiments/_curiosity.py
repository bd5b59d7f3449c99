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
consolidation pass after the loop (beyond the paper; on by default, for
regions that hold at least 32 pushes) trains each region model on all the pushes of its region, D_0's included
(:meth:`~curio.intrinsic.RegionLearner.consolidate`). Each machine is tested on
D_0 u D_1 of the active run (the paper's Table 1 protocol; D_1 is the data the
active loop made) and on a common held-out set of uniformly random pushes
over all positions (the same for every machine, so the comparison is fair).

Each loop checkpoints its whole state every few pushes; ``resume`` continues a
killed run to the same result as an uninterrupted one. Each loop and each
offline training logs its metrics as they happen through a torchrl logger
(``cfg.logger``; one stream each: :mod:`curio.experiments._metrics`).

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

import dataclasses
import os
import time
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from curio._engine import Engine, make_engine
from curio._io import atomic_write_text
from curio._machine import record_machine
from curio.experiments._config import D0_POSITIONS, RESUME_FREE, CuriosityConfig
from curio.experiments._curiosity_plots import write_figures
from curio.experiments._curves import learning_curves, write_curves
from curio.experiments._data import (
    _prepare_data,
    push_positions,
)
from curio.experiments._loop import _loop_job, restore_learner, run_loop
from curio.experiments._methods import (
    ALL_METHODS,
    FLOOR_METHODS,
    METHODS,
    interest_factory,
)
from curio.experiments._publish import finite_json
from curio.experiments._report import format_table
from curio.experiments._scoring import score_seed, table1
from curio.experiments._run_folder import (
    RUN_FORMAT,
    _start_run_folder,
    load_config,
    load_loop_result,
)
from curio.experiments._stats import (
    format_statistics,
    paired_statistics,
    write_statistics,
)
from curio.intrinsic import RegionLearner
from curio.world_models import (
    load_checkpoint,
)

# Where the experiment's other modules, scripts and tests found these names before the split by job.
from curio.experiments._data import _dataset, _offline_models  # noqa: E402, F401
from curio.experiments._loop import _loop_env_seed  # noqa: E402, F401
from curio.experiments._run_folder import _check_run_methods, _load_loop, _map_jobs, _require_finished  # noqa: E402, F401

__all__ = ["METHODS", "ALL_METHODS", "FLOOR_METHODS", "D0_POSITIONS", "RESUME_FREE", "RUN_FORMAT", "CuriosityConfig", "run_loop", "run_curiosity_experiment",
           "load_config", "load_loop_result", "restore_learner", "format_table", "interest_factory", "push_positions"]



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
        for method in cfg.methods:
            res = run_loop(models[seed], cfg, method, seed, folder / method, d0=d0, test=test)
            results[(method, seed)] = res
            learners[(method, seed)] = restore_learner(models[seed], cfg, method, res["learner"])
        per_seed.append(score_seed(cfg, seed, d0, test, models[seed], results, learners))

    table = table1(cfg, per_seed, loops_seconds)
    atomic_write_text(out / "table1.json", finite_json(table, str(out / "table1.json")))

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
