"""Tuning the consolidation pass on a finished run's loops, without running the loops again.

Every loop of a finished curiosity run keeps its region models as the loop
left them (``models_before_consolidation``). :func:`reconsolidate` trains
those models again with another :class:`ConsolidationSetting` (the same
:meth:`~curio.intrinsic.RegionLearner.consolidate` pass the experiment runs)
and scores the machine on the run's held-out pushes and on D_0 u D_1 of the
seed's active loop (Table 1's test set). :func:`tune_consolidation` does it
for every loop and setting on an engine and compares each setting with no
consolidation, paired by seed. Run it on a run made with seeds that the
reported table does not use (``--seed-offset 100``), so that the setting
chosen is not chosen on the reported seeds.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import torch

from curio._checks import is_finite_number, is_int
from curio._engine import Engine
from curio._threads import torch_threads
from curio.experiments._run_folder import _check_run_methods, _load_loop, _map_jobs, _require_finished, load_config
from curio.experiments._seeds import stream_seed
from curio.experiments._stats import paired

__all__ = ["ConsolidationSetting", "reconsolidate", "tune_consolidation"]

_SETTING = re.compile(r"^(\d+):([0-9.eE+-]+):([0-9.eE+-]+):([0-9.eE+-]+)(?::(\d+))?$")


@dataclasses.dataclass(frozen=True)
class ConsolidationSetting:
    """One setting of the consolidation pass (:meth:`~curio.intrinsic.RegionLearner.consolidate`).

    Attributes:
        epochs: epochs per region model (0: no consolidation).
        lr: learning rate of the pass.
        lr_decay: factor on the learning rate after each epoch.
        holdout: share of a region's pushes held out to pick the best epoch (0: all of them pick it).
        min_pushes: regions with fewer pushes keep their models (1: every region is consolidated).

    Examples:
        >>> ConsolidationSetting.parse("150:0.03:0.99:0.2")
        ConsolidationSetting(epochs=150, lr=0.03, lr_decay=0.99, holdout=0.2, min_pushes=1)
        >>> ConsolidationSetting.parse("150:0.03:0.99:0:16").name
        '150:0.03:0.99:0:16'
        >>> ConsolidationSetting.parse("none").name
        'none'
    """

    epochs: int
    lr: float = 0.03
    lr_decay: float = 0.99
    holdout: float = 0.0
    min_pushes: int = 1

    def __post_init__(self) -> None:
        if not is_int(self.epochs) or self.epochs < 0:
            raise ValueError(f"ConsolidationSetting.epochs must be an int >= 0, got {self.epochs!r}")
        if not is_int(self.min_pushes) or self.min_pushes < 1:
            raise ValueError(f"ConsolidationSetting.min_pushes must be an int >= 1, got {self.min_pushes!r}")
        for name, low, high in (("lr", 0.0, math.inf), ("lr_decay", 0.0, 1.0), ("holdout", 0.0, 1.0)):
            v = getattr(self, name)
            ok = is_finite_number(v)
            if not ok or not (low < v <= high if name != "holdout" else low <= v < high):
                what = "in [0, 1)" if name == "holdout" else ("in (0, 1]" if name == "lr_decay" else "> 0")
                raise ValueError(f"ConsolidationSetting.{name} must be a finite number {what}, got {v!r}")

    @classmethod
    def parse(cls, text: str) -> ConsolidationSetting:
        """``"none"`` (no pass) or ``"EPOCHS:LR:LR_DECAY:HOLDOUT[:MIN_PUSHES]"``, e.g. ``"150:0.03:0.99:0"``."""
        if not isinstance(text, str):
            raise ValueError(f"a consolidation setting must be a string, got {type(text).__name__}")
        if text == "none":
            return cls(0)
        m = _SETTING.match(text)
        if m is None:
            raise ValueError(f"a consolidation setting must be 'none' or EPOCHS:LR:LR_DECAY:HOLDOUT[:MIN_PUSHES] "
                             f"(e.g. 150:0.03:0.99:0.2 or 150:0.03:0.99:0:16), got {text!r}")
        try:
            return cls(int(m.group(1)), float(m.group(2)), float(m.group(3)), float(m.group(4)),
                       1 if m.group(5) is None else int(m.group(5)))
        except ValueError as e:
            raise ValueError(f"bad consolidation setting {text!r}: {e}") from None

    @property
    def name(self) -> str:
        """``"none"`` or ``"EPOCHS:LR:LR_DECAY:HOLDOUT"``, with ``":MIN_PUSHES"`` when it is not 1."""
        if self.epochs == 0:
            return "none"
        name = f"{self.epochs}:{self.lr:g}:{self.lr_decay:g}:{self.holdout:g}"
        return name if self.min_pushes == 1 else f"{name}:{self.min_pushes}"


@torch_threads(1)
def reconsolidate(out: str | Path, method: str, seed: int, setting: ConsolidationSetting) -> dict[str, Any]:
    """Consolidate a finished loop's machine again with ``setting`` and score it.

    The region models are those the loop left before its own consolidation;
    the pass's generator is seeded from (seed, method), so every setting starts
    from the same state and a result does not depend on the order of jobs.

    Args:
        out: a finished run folder of :func:`~curio.experiments.run_curiosity_experiment`.
        method: one of the run's methods.
        seed: one of the run's seeds.
        setting: the consolidation to apply.

    Returns:
        ``{"method", "seed", "setting", "heldout_avg_sse", "avg_sse"}`` (``avg_sse``: on D_0 u D_1 of
        the seed's active loop, or of this loop's when the run has no active loop).

    Raises:
        ValueError: ``method`` or ``seed`` is not the run's, or ``setting`` is not a ConsolidationSetting.
        FileNotFoundError: the loop has not finished.
    """
    out = Path(out)
    if not isinstance(setting, ConsolidationSetting):
        raise ValueError(f"setting must be a ConsolidationSetting, got {type(setting).__name__}")
    cfg, model, test, res, learner, d0 = _load_loop(out, method, seed, with_d0=True)  # restored once, replaying D_0
    d1 = res["pushes"] if "active" not in cfg.methods or method == "active" else _load_loop(out, "active", seed, cfg).result["pushes"]
    before = res["models_before_consolidation"]
    if sorted(before) != sorted(learner.models):
        raise ValueError(f"{str(out)!r}: the loop's models before consolidation {sorted(before)} are not its regions")
    for k, sd in before.items():
        learner.models[k].load_state_dict(sd)
    learner.generator.manual_seed(stream_seed(seed, "reconsolidation", method))
    learner.consolidate(setting.epochs, lr=setting.lr, lr_decay=setting.lr_decay, holdout=setting.holdout,
                        min_pushes=setting.min_pushes)
    ens = learner.ensemble()
    union = torch.cat([d0, d1], 0)
    return {"method": method, "seed": seed, "setting": setting.name,
            "heldout_avg_sse": float(ens.sequence_errors(test).mean()),
            "avg_sse": float(ens.sequence_errors(union).mean())}


def _job(args: tuple) -> dict[str, Any]:
    out, method, seed, setting = args
    return reconsolidate(out, method, seed, setting)


def tune_consolidation(
    out: str | Path,
    settings: list[ConsolidationSetting],
    *,
    methods: list[str] | None = None,
    engine: Engine | None = None,
    workers: int | None = None,
    resamples: int = 10_000,
    progress: bool = True,
) -> dict[str, Any]:
    """Every setting on every loop of a finished run, compared with no consolidation, paired by seed.

    Args:
        out: the finished run folder.
        settings: the settings to try (no consolidation is always added as the reference).
        methods: the run's methods to tune on (default all of them).
        engine: where the jobs run (default: the local pool of ``workers`` processes).
        workers: processes of the default pool (default: all cores).
        resamples: bootstrap resamples of the paired intervals.
        progress: show a progress bar.

    Returns:
        ``{"run", "seeds", "rows": [per loop and setting], "summary": {method: {setting: {"heldout_avg_sse",
        "avg_sse", "heldout_vs_none", "d0_d1_vs_none"}}}}``; the ``*_vs_none`` entries are
        :func:`~curio.experiments.paired` with no consolidation as the rival (a positive
        ``mean_difference``: the setting is better).
    """
    out = Path(out)
    cfg = load_config(out)
    methods = _check_run_methods(cfg, list(cfg.methods) if methods is None else list(methods))
    if not settings or not all(isinstance(s, ConsolidationSetting) for s in settings):
        raise ValueError("settings must be a non-empty list of ConsolidationSetting")
    all_settings = [ConsolidationSetting(0), *[s for s in dict.fromkeys(settings) if s.epochs > 0]]
    jobs = [(str(out), m, s, st) for m in methods for s in cfg.seed_list for st in all_settings]
    _require_finished(out, cfg, methods)  # before any work
    rows = _map_jobs(_job, jobs, engine=engine, workers=workers, progress=progress, desc="consolidations")
    summary: dict[str, Any] = {}
    for m in methods:
        per = {st.name: [r for r in rows if r["method"] == m and r["setting"] == st.name] for st in all_settings}
        none = per["none"]
        summary[m] = {}
        for name, rs in per.items():
            entry: dict[str, Any] = {"heldout_avg_sse": sum(r["heldout_avg_sse"] for r in rs) / len(rs),
                                     "avg_sse": sum(r["avg_sse"] for r in rs) / len(rs)}
            if name != "none" and len(rs) >= 2:
                for key, label in (("heldout_avg_sse", "heldout_vs_none"), ("avg_sse", "d0_d1_vs_none")):
                    entry[label] = paired(
                        [r[key] for r in rs], [r[key] for r in none], resamples=resamples)
            summary[m][name] = entry
    return {"run": str(out), "scenario": cfg.scenario, "seeds": cfg.seed_list, "rows": rows, "summary": summary}
