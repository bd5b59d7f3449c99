"""Sweeps: the curiosity loop over a grid of settings and seeds, on the local pool or a Ray cluster.

A sweep is a base :class:`~curio.experiments.CuriosityConfig`, a grid over
some of its fields (``method`` for the loop's method, and any other field of
the config: ``epsilon``, ``kappa``, ... and every field added to it later) and
``base.seeds`` seeds. Every (setting, seed) pair is one run: one loop, run by
:func:`~curio.experiments.run_loop` as one job of the engine (a process of the
local pool, or a Ray task that resumes from its checkpoint when Ray reruns it),
then scored on the held-out set and on its own D_0 u D_1.

The sweep folder (``base.out``) holds::

    sweep.json                       what the sweep is (base settings, grid, baseline)
    data/<key>/                      held-out set, D_0 and offline model per seed, shared by
                                     every setting whose data-shaping fields agree
    runs/<setting>/seed_<k>/         one run: the loop's checkpoint.pt/result.pt and, once
                                     finished, metrics.json
    sweep_table.json, sweep_table.csv

A setting's folder is named by its options (``method=active,epsilon=0.1``).
Resuming a sweep skips the finished runs (their ``metrics.json`` is checked to
be theirs) and continues the unfinished ones from their checkpoints.

Fields that only shape the loops (:data:`LOOP_FIELDS`) share the data; any
other field, a new one included, gets its own data per value (always correct,
at worst slower; add a loop-only field to :data:`LOOP_FIELDS` to share).

The table has, per setting, the mean over seeds and a seeded percentile
bootstrap 95 % CI of each metric (``torchrl.collectors.bootstrap_estimate``),
and the paired difference (setting - baseline, same seeds) of ``metric``
against the baseline setting with its CI and the share of seeds on which the
setting's error is lower (``torchrl.collectors.paired_comparison``).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import logging
import math
import os
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torchrl.collectors import bootstrap_estimate, paired_comparison
from tqdm.auto import tqdm

import curio
from curio._checks import is_int
from curio._engine import Engine
from curio._io import atomic_write_json, atomic_write_text, clean_leftovers, fresh_dir, read_json_marker
from curio._machine import record_machine
from curio.envs import load_dataset
from curio.experiments._config import RESUME_FREE, CuriosityConfig
from curio.experiments._curiosity import _loop_engine
from curio.experiments._data import _model_digest, _prepare_data
from curio.experiments._loop import restore_learner, run_loop
from curio.experiments._methods import METHODS
from curio.world_models import load_checkpoint

__all__ = ["SWEEP_FORMAT", "METRICS", "LOOP_FIELDS", "parse_grid", "parse_assignment", "sweep_settings",
           "setting_name", "run_sweep", "load_sweep", "format_sweep_table"]

SWEEP_FORMAT = "curio.curiosity_sweep"
_SWEEP_VERSION = 1
_RUN_RESULT = "curio.curiosity_sweep_run"
METRICS: tuple[str, ...] = ("heldout_avg_sse", "own_d0_d1_avg_sse")
# Fields that shape only the loops, not D_0, the held-out set or the offline model.
LOOP_FIELDS: tuple[str, ...] = (
    "methods", "iterations", "kappa", "epsilon", "n_candidates", "updates_per_push", "batch_size", "error_timing",
    "lr", "replay_d0", "consolidate_epochs", "consolidate_lr", "consolidate_lr_decay", "consolidate_holdout",
    "consolidate_min_pushes",
    "checkpoint_every",
)
# Fields a grid cannot vary: the sweep's own (folder, seeds, the method dimension) and those that cannot change results.
_NOT_IN_GRID = frozenset({"out", "seeds", "methods", *RESUME_FREE})


def _grid_fields() -> dict[str, Any]:
    hints = typing.get_type_hints(CuriosityConfig)
    return {f.name: hints[f.name] for f in dataclasses.fields(CuriosityConfig) if f.name not in _NOT_IN_GRID}


def _convert(name: str, text: str) -> Any:
    """``text`` as a value of field ``name`` (its type hint decides); ``none`` is None where the field admits it."""
    if name == "method":
        if text not in METHODS:
            raise ValueError(f"grid method: {text!r} is not one of {list(METHODS)}")
        return text
    fields = _grid_fields()
    if name not in fields:
        raise ValueError(f"grid: {name!r} is not a setting a sweep can vary; it accepts method and "
                         f"{sorted(fields)}")
    tp = fields[name]
    args = typing.get_args(tp)
    optional = type(None) in args
    inner = next((a for a in args if a is not type(None)), tp) if args else tp
    if optional and text.lower() == "none":
        return None
    try:
        if inner is bool:
            if text.lower() not in ("true", "false"):
                raise ValueError
            return text.lower() == "true"
        if inner is int:
            return int(text)
        if inner is float:
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        if inner is str:
            return text
    except ValueError:
        what = {float: "a finite number", int: "an int", bool: "true or false"}.get(inner, str(inner))
        raise ValueError(f"grid {name}: {text!r} is not {what}{' (or none)' if optional else ''}") from None
    raise ValueError(f"grid: {name!r} (of type {tp}) cannot be swept; sweep method or a number, bool or string setting")


def parse_assignment(spec: str) -> tuple[str, list[Any]]:
    """``"name=v1,v2"`` as ``(name, [v1, v2])``, each value converted to the field's type.

    Examples:
        >>> parse_assignment("epsilon=0.1,0.3")
        ('epsilon', [0.1, 0.3])
    """
    if not isinstance(spec, str) or spec.count("=") != 1 or not spec.split("=")[0] or not spec.split("=")[1]:
        raise ValueError(f"a grid entry is NAME=V1,V2,... (e.g. epsilon=0.1,0.3), got {spec!r}")
    name, values = spec.split("=")
    name = name.strip().replace("-", "_")
    texts = [v.strip() for v in values.split(",")]
    if any(not t for t in texts):
        raise ValueError(f"grid {name}: empty value in {spec!r}")
    converted = [_convert(name, t) for t in texts]
    if len(set(map(repr, converted))) != len(converted):
        raise ValueError(f"grid {name}: values repeat in {spec!r}")
    return name, converted


def parse_grid(specs: Sequence[str]) -> dict[str, list[Any]]:
    """A grid from ``["name=v1,v2", ...]`` (the command line's ``--grid``), in the order given.

    Examples:
        >>> parse_grid(["method=active,random", "kappa=10,17"])
        {'method': ['active', 'random'], 'kappa': [10, 17]}
    """
    grid: dict[str, list[Any]] = {}
    for spec in specs:
        name, values = parse_assignment(spec)
        if name in grid:
            raise ValueError(f"grid: {name!r} is given twice")
        grid[name] = values
    return grid


def sweep_settings(grid: Mapping[str, Sequence[Any]], methods: Sequence[str] = METHODS) -> list[dict[str, Any]]:
    """Every setting of the grid (its cartesian product), ``method`` first; ``methods`` where the grid has no ``method``.

    Examples:
        >>> sweep_settings({"kappa": [10, 17]}, methods=("active",))
        [{'method': 'active', 'kappa': 10}, {'method': 'active', 'kappa': 17}]
    """
    dims = {"method": list(grid.get("method", methods)), **{k: list(v) for k, v in grid.items() if k != "method"}}
    return [dict(zip(dims, combo)) for combo in itertools.product(*dims.values())]


def _fmt(value: Any) -> str:
    return "none" if value is None else str(value).replace(os.sep, "_")


def setting_name(setting: Mapping[str, Any]) -> str:
    """The folder name of a setting: its options, ``name=value`` joined by commas.

    Examples:
        >>> setting_name({"method": "active", "epsilon": 0.1})
        'method=active,epsilon=0.1'
    """
    return ",".join(f"{k}={_fmt(v)}" for k, v in setting.items())


def _setting_config(base: CuriosityConfig, setting: Mapping[str, Any]) -> CuriosityConfig:
    values = {k: v for k, v in setting.items() if k != "method"}
    try:
        return dataclasses.replace(base, methods=(setting["method"],), **values)
    except (TypeError, ValueError) as e:
        raise ValueError(f"setting {setting_name(setting)}: {e}") from None


def _data_config(cfg: CuriosityConfig, base: CuriosityConfig) -> CuriosityConfig:
    """The settings that shape a setting's data: its own, with every loop-only field at the base's value."""
    return dataclasses.replace(cfg, progress=False, **{k: getattr(base, k) for k in LOOP_FIELDS})


def _description(base: CuriosityConfig, grid: Mapping[str, Sequence[Any]], baseline: Mapping[str, Any], metric: str,
                 n_resamples: int, ci_seed: int) -> dict[str, Any]:
    return {"format": SWEEP_FORMAT, "format_version": _SWEEP_VERSION, "curio_version": curio.__version__,
            "base": base.stored(), "grid": {k: list(v) for k, v in grid.items()}, "baseline": dict(baseline),
            "metric": metric, "n_resamples": n_resamples, "ci_seed": ci_seed}


def _read_sweep(out: Path) -> dict[str, Any] | None:
    return read_json_marker(out / "sweep.json", SWEEP_FORMAT)


def load_sweep(out: str | os.PathLike) -> dict[str, Any]:
    """What the sweep in ``out`` is (for resuming it): ``{"base": CuriosityConfig, "grid", "baseline", "metric",
    "n_resamples", "ci_seed"}``, ``base.out`` set to ``out``.

    Raises:
        FileNotFoundError: no sweep in ``out``.
        ValueError: ``sweep.json`` is not a curio sweep's, or is malformed.
    """
    out = Path(out)
    if not (out / "sweep.json").is_file():
        raise FileNotFoundError(f"no sweep to resume at out={str(out)!r} (sweep.json missing)")
    d = _read_sweep(out)
    if d is None or d.get("format_version") != _SWEEP_VERSION:
        raise ValueError(f"{str(out / 'sweep.json')!r} is not the description of a curio sweep ({SWEEP_FORMAT!r}, "
                         f"version {_SWEEP_VERSION})")
    try:
        stored = {k: tuple(v) if isinstance(v, list) else v for k, v in d["base"].items()}
        base = CuriosityConfig(**stored, out=str(out))
        return {"base": base, "grid": dict(d["grid"]), "baseline": dict(d["baseline"]), "metric": d["metric"],
                "n_resamples": d["n_resamples"], "ci_seed": d["ci_seed"]}
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{str(out / 'sweep.json')!r} is corrupt ({type(e).__name__}: {e})") from None


def _sweep_job(args: tuple) -> dict[str, Any]:
    """One run: the loop (resumed from its checkpoint if there is one), scored, ``metrics.json`` written."""
    model_path, d0_path, heldout_path, cfg_dict, method, seed, folder = args
    torchrl_log = logging.getLogger("torchrl")
    level = torchrl_log.level
    torchrl_log.setLevel(logging.WARNING)  # its replay buffers log every storage they make; quiet inside a job
    try:
        return _sweep_run(model_path, d0_path, heldout_path, cfg_dict, method, seed, folder)
    finally:
        torchrl_log.setLevel(level)


def _sweep_run(model_path, d0_path, heldout_path, cfg_dict, method, seed, folder) -> dict[str, Any]:
    torch.set_num_threads(1)
    cfg = CuriosityConfig(**cfg_dict)
    cfg.progress = False
    model = load_checkpoint(model_path)
    owner = {"run": cfg.digest(), "method": method, "seed": seed, "model": _model_digest(model)}
    d0, test = load_dataset(d0_path), load_dataset(heldout_path)
    res = run_loop(model, cfg, method, seed, folder, d0=d0)
    ens = restore_learner(load_checkpoint(model_path), cfg, method, res["learner"]).ensemble()
    metrics = {"heldout_avg_sse": float(ens.sequence_errors(test).mean()),
               "own_d0_d1_avg_sse": float(ens.sequence_errors(torch.cat([d0, res["pushes"]], 0)).mean()),
               "n_regions": len(ens.members), "pushes": int(res["pushes"].batch_size[0])}
    atomic_write_json(Path(folder) / "metrics.json", {"format": _RUN_RESULT, "owner": owner, "metrics": metrics})
    return metrics


def _finished(folder: Path, owner: dict[str, Any], iterations: int) -> dict[str, Any] | None:
    """The metrics of a finished run in ``folder`` if they are this run's, else None (the run is (re)done)."""
    d = read_json_marker(folder / "metrics.json", _RUN_RESULT)
    if d is None or d.get("owner") != owner:
        return None
    m = d.get("metrics")
    ok = (isinstance(m, dict) and all(isinstance(m.get(k), float) and math.isfinite(m[k]) for k in METRICS)
          and m.get("pushes") == iterations and (folder / "result.pt").is_file())
    return m if ok else None


def _stats(values: list[float], n_resamples: int, ci_seed: int) -> dict[str, float]:
    t = torch.tensor(values, dtype=torch.float64)
    ci = bootstrap_estimate(t, statistic="mean", num_resamples=n_resamples,
                            generator=torch.Generator().manual_seed(ci_seed))
    return {"mean": float(t.mean()), "ci_low": float(ci["ci_low"]), "ci_high": float(ci["ci_high"])}


def _paired(values: list[float], base: list[float], n_resamples: int, ci_seed: int) -> dict[str, float]:
    """setting - baseline on the same seeds: mean, bootstrap CI, and the share of seeds where the setting is lower."""
    t, b = torch.tensor(values, dtype=torch.float64), torch.tensor(base, dtype=torch.float64)
    r = paired_comparison(b, t, statistic="mean", num_resamples=n_resamples,
                          generator=torch.Generator().manual_seed(ci_seed))  # baseline - setting
    return {"delta": float((t - b).mean()), "ci_low": 0.0 - float(r["ci_high"]) + 0.0, "ci_high": 0.0 - float(r["ci_low"]) + 0.0,
            "p_lower": float(r["probability_of_improvement"])}


def run_sweep(
    base: CuriosityConfig,
    grid: Mapping[str, Sequence[Any]],
    *,
    baseline: Mapping[str, Any] | None = None,
    metric: str = "heldout_avg_sse",
    resume: bool = False,
    overwrite: bool = False,
    engine: str | Engine | None = None,
    ray_address: str | None = None,
    n_resamples: int = 1000,
    ci_seed: int = 0,
) -> dict[str, Any]:
    """Run (or resume) a sweep in ``base.out``; writes and prints its table.

    Args:
        base: the settings every run starts from; ``base.out`` is the sweep folder, ``base.seeds`` the
            seeds (0, 1, ...), ``base.methods`` the methods where the grid has no ``method``.
        grid: values per setting name (``method`` or a field of :class:`CuriosityConfig`), e.g.
            ``{"epsilon": [0.1, 0.3], "kappa": [10, 17]}`` (see :func:`parse_grid`).
        baseline: the options of the baseline setting; a partial one (``{"method": "random"}``)
            compares every setting with the one that differs from it only there (default: the first setting).
        metric: the metric of the paired comparison, one of :data:`METRICS`.
        resume: continue the sweep in ``base.out`` (its description must equal this one).
        overwrite: replace a sweep already in ``base.out``.
        engine: where the runs go: ``None``/``"local"`` (the process pool of ``base.workers``),
            ``"ray"`` or a :class:`curio.Engine` (left open); D_0 is collected on a Ray engine too.
        ray_address: the cluster of ``engine="ray"`` (``None``: a local Ray instance).
        n_resamples: bootstrap resamples of every CI.
        ci_seed: seed of the bootstrap resamples.

    Returns:
        The table: ``{"metric", "baseline", "grid", "seeds", "rows": [...]}`` (also ``sweep_table.json``/``.csv``).

    Raises:
        ValueError: a bad grid, baseline or metric (named), or a sweep folder of another sweep.
        FileExistsError, FileNotFoundError: as for :func:`~curio.experiments.run_curiosity_experiment`.
    """
    if not isinstance(base, CuriosityConfig):
        raise TypeError(f"base must be a CuriosityConfig, got {type(base).__name__}")
    if not isinstance(grid, Mapping):
        raise TypeError(f"grid must be a mapping of setting names to lists of values, got {type(grid).__name__}")
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {list(METRICS)}, got {metric!r}")
    if not is_int(n_resamples) or n_resamples < 1:
        raise ValueError(f"n_resamples must be a positive int, got {n_resamples!r}")
    if not is_int(ci_seed) or ci_seed < 0:
        raise ValueError(f"ci_seed must be an int >= 0, got {ci_seed!r}")
    if not isinstance(resume, bool) or not isinstance(overwrite, bool) or (resume and overwrite):
        raise ValueError(f"resume and overwrite are bools that exclude each other, got {resume!r} and {overwrite!r}")
    for name, values in grid.items():
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or not values:
            raise ValueError(f"grid {name}: a non-empty list of values, got {values!r}")
        if name != "method" and name not in _grid_fields():
            raise ValueError(f"grid: {name!r} is not a setting a sweep can vary; it accepts method and "
                             f"{sorted(_grid_fields())}")
        if len(set(map(repr, values))) != len(values):
            raise ValueError(f"grid {name}: values repeat in {list(values)}")
    settings = sweep_settings(grid, base.methods)
    cfgs = {setting_name(s): _setting_config(base, s) for s in settings}
    baseline = dict(baseline or settings[0])
    unknown = sorted(set(baseline) - set(settings[0]))
    if unknown:
        raise ValueError(f"baseline: {unknown} are not dimensions of the grid {list(settings[0])}")
    names = [setting_name(s) for s in settings]
    base_of = {setting_name(s): setting_name({**s, **baseline}) for s in settings}
    missing = sorted({b for b in base_of.values() if b not in cfgs})
    if missing:
        raise ValueError(f"baseline {baseline}: the grid has no setting {missing[0]}")

    out = Path(base.out)
    clean_leftovers(out)
    desc = _description(base, grid, baseline, metric, n_resamples, ci_seed)
    if resume:
        existing = _read_sweep(out) if out.is_dir() else None
        if existing is None:
            raise FileNotFoundError(f"no sweep to resume at out={str(out)!r} (sweep.json missing)")
        if {k: v for k, v in existing.items() if k != "curio_version"} != json.loads(
                json.dumps({k: v for k, v in desc.items() if k != "curio_version"})):
            raise ValueError(f"out={str(out)!r} holds another sweep (other settings, grid or baseline) than the one resumed")
    else:
        state = "finished" if (out / "sweep_table.json").exists() else "unfinished"
        fresh_dir(out, "sweep.json", desc, overwrite=overwrite, ours=lambda p: _read_sweep(p) is not None, what="sweep",
                  hint=f"it is {state}: continue it with --resume {str(out)!r}, or replace it with --overwrite")
    record_machine(out, resumed=resume)

    # The data of every group of settings that share it, then one job per unfinished run.
    data_cfgs = {name: _data_config(cfg, base) for name, cfg in cfgs.items()}
    groups = {d.digest()[:16]: d for d in data_cfgs.values()}
    jobs, done, where = [], {}, []
    digests: dict[Path, str] = {}
    bar = tqdm(total=len(names) * base.seeds, desc="sweep", unit="run", disable=not base.progress)
    runner = _loop_engine(base, len(names) * base.seeds, engine, ray_address)
    try:
        for key, dcfg in groups.items():
            bar.set_postfix_str(f"data {key[:8]}")
            _prepare_data(dcfg, out / "data" / key, runner if runner.kind == "ray" else None)
        bar.set_postfix_str("")
        for name in names:
            cfg, key = cfgs[name], data_cfgs[name].digest()[:16]
            for seed in range(base.seeds):
                d = out / "data" / key
                folder = out / "runs" / name / f"seed_{seed}"
                model_path = d / f"seed_{seed}" / "offline.pt"
                if model_path not in digests:
                    digests[model_path] = _model_digest(load_checkpoint(model_path))
                owner = {"run": cfg.digest(), "method": cfg.methods[0], "seed": seed, "model": digests[model_path]}
                m = _finished(folder, owner, cfg.iterations)
                if m is not None:
                    done[(name, seed)] = m
                    bar.update(1)
                    continue
                folder.mkdir(parents=True, exist_ok=True)
                jobs.append((str(model_path), str(d / f"seed_{seed}" / "d0"), str(d / "heldout"),
                             dataclasses.asdict(cfg), cfg.methods[0], seed, str(folder)))
                where.append((name, seed))
        for i, metrics in runner.map_unordered(_sweep_job, jobs):
            done[where[i]] = metrics
            bar.update(1)
    finally:
        bar.close()
        if runner is not engine:
            runner.close()

    rows = []
    for name, setting in zip(names, settings):
        per_seed = {k: [done[(name, s)][k] for s in range(base.seeds)] for k in (*METRICS, "n_regions")}
        row: dict[str, Any] = {"setting": name, "options": setting, "n_seeds": base.seeds, "per_seed": per_seed}
        for k in METRICS:
            row[k] = _stats(per_seed[k], n_resamples, ci_seed)
        b = base_of[name]
        row["vs_baseline"] = {"baseline": b, **_paired(per_seed[metric], [done[(b, s)][metric] for s in range(base.seeds)],
                                                       n_resamples, ci_seed)}
        rows.append(row)
    table = {"metric": metric, "baseline": baseline, "grid": {k: list(v) for k, v in grid.items()},
             "seeds": base.seeds, "confidence": 0.95, "n_resamples": n_resamples, "ci_seed": ci_seed,
             "base": base.stored(), "curio_version": curio.__version__, "rows": rows}
    atomic_write_json(out / "sweep_table.json", table)
    atomic_write_text(out / "sweep_table.csv", _csv(table))
    print(format_sweep_table(table))
    return table


def _csv(table: dict[str, Any]) -> str:
    dims = list(table["rows"][0]["options"])
    head = ["setting", *dims, "n_seeds"]
    for k in METRICS:
        head += [f"{k}_mean", f"{k}_ci_low", f"{k}_ci_high"]
    head += ["baseline", f"delta_{table['metric']}", "delta_ci_low", "delta_ci_high", "p_lower"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(head)
    for r in table["rows"]:
        v = r["vs_baseline"]
        w.writerow([r["setting"], *(r["options"][d] for d in dims), r["n_seeds"],
                    *(f"{r[k][s]:.6g}" for k in METRICS for s in ("mean", "ci_low", "ci_high")),
                    v["baseline"], *(f"{v[s]:.6g}" for s in ("delta", "ci_low", "ci_high", "p_lower"))])
    return buf.getvalue()


def format_sweep_table(table: dict[str, Any]) -> str:
    """The sweep's table as text: per setting the mean [95 % CI] of each metric and the paired difference."""
    m = table["metric"]
    width = max(len("setting"), *(len(r["setting"]) for r in table["rows"])) + 2
    lines = [f"{table['seeds']} seeds; {m} difference: setting - baseline on the same seeds (p_lower: share of seeds "
             "where the setting's error is lower)",
             f"{'setting':<{width}}" + "".join(f"{k + ' [95% CI]':>34}" for k in METRICS) + f"{'difference [95% CI]':>34}"
             + f"{'p_lower':>9}  baseline"]
    for r in table["rows"]:
        cells = "".join(f"{r[k]['mean']:>12.5f} [{r[k]['ci_low']:.5f}, {r[k]['ci_high']:.5f}]" for k in METRICS)
        v = r["vs_baseline"]
        diff = "" if v["baseline"] == r["setting"] else f"{v['delta']:>+12.5f} [{v['ci_low']:+.5f}, {v['ci_high']:+.5f}]"
        lines.append(f"{r['setting']:<{width}}{cells}{diff:>34}{v['p_lower']:>9.2f}  "
                     f"{'(baseline)' if v['baseline'] == r['setting'] else v['baseline']}")
    return "\n".join(lines)
