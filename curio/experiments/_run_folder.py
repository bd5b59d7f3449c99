"""A curiosity run's folder: its description (config.json, format version), started, resumed or read back,
and the finished loops read from it for analyses."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

from tensordict import TensorDictBase
from tqdm.auto import tqdm

import curio
from curio._checks import is_int
from curio._engine import Engine, make_engine
from curio._io import check_closed, clean_leftovers, fresh_dir, read_json_marker
from curio.envs import (
    load_dataset,
)
from curio.experiments._config import _STORED_IF_SET, RESUME_FREE, CuriosityConfig
from curio.experiments._data import _model_digest
from curio.experiments._loop import _RESULT_KIND, _read_loop_file, restore_learner
from curio.intrinsic import RegionLearner
from curio.world_models import (
    LSTMWorldModel,
    load_checkpoint,
)


RUN_FORMAT = "curio.curiosity_run"
_RUN_VERSION = 2
# What each format version was (for the message that refuses an older run folder).
_OLD_VERSIONS: dict[int, str] = {1: "its random streams were seeded by list positions and offsets"}


def _read_run(out: Path) -> dict[str, Any] | None:
    """The run description in ``out/config.json`` if curio wrote it, else None."""
    return read_json_marker(out / "config.json", RUN_FORMAT)


def _check_version(d: dict[str, Any], path: Path) -> None:
    """Refuse a run description of another format version, saying how to re-run it."""
    version = d.get("format_version")
    if version == _RUN_VERSION:
        return
    why = f" ({_OLD_VERSIONS[version]})" if version in _OLD_VERSIONS else ""
    raise ValueError(f"{str(path)!r} has format_version {version!r}{why}; this curio reads {_RUN_VERSION} only: "
                     "re-run the experiment in a new folder with the same settings (curiosity_collect.py "
                     f"--config {str(path)!r} --out NEW_FOLDER)")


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
    _check_version(d, path)
    if not isinstance(d.get("config"), dict):
        raise ValueError(f"{str(path)!r} is corrupt: it holds no config")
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



def _start_run_folder(cfg: CuriosityConfig, resume: bool, overwrite: bool) -> Path:
    """Make ``cfg.out`` this run's folder: new, resumed, or (``overwrite``) a curio run replaced, safe against a kill."""
    out = check_closed(cfg.out, what="run folder")
    clean_leftovers(out)
    desc = {"format": RUN_FORMAT, "format_version": _RUN_VERSION, "curio_version": curio.__version__, "config": cfg.stored()}
    existing = _read_run(out) if out.is_dir() else None
    if resume:
        if existing is None:
            raise FileNotFoundError(f"no experiment to resume at out={str(out)!r} (config.json missing)")
        _check_version(existing, out / "config.json")
        if existing.get("config") != json.loads(json.dumps(cfg.stored())):
            raise ValueError(f"out={str(out)!r} holds an experiment with another config than the one resumed")
        return out
    state = "finished" if (out / "table1.json").exists() else "unfinished"
    return fresh_dir(out, "config.json", desc, overwrite=overwrite, ours=lambda p: _read_run(p) is not None,
                     what="curiosity run",
                     hint=f"it is {state}: continue it with --resume {str(out)!r}, or replace it with --overwrite")
