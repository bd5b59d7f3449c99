"""Tune the consolidation pass on a finished curiosity run, without running its loops again.

Each loop's region models, as the loop left them, are consolidated again with
every setting given (EPOCHS:LR:LR_DECAY:HOLDOUT[:MIN_PUSHES], and always none) and scored
on the run's held-out pushes and on D_0 u D_1 of the seed's active loop.
Prints, per method and setting, the mean Avg SSE and the paired difference
against no consolidation (bootstrap 95% CI, wins per seed), and writes
RUN/consolidation_tuning.json and .csv. Tune on seeds the reported table does
not use:

    python scripts/curiosity_collect.py --out runs/tune_paper --seed-offset 100 --seeds 3
    python scripts/tune_consolidation.py --run runs/tune_paper
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import csv
import dataclasses
import io
import sys
from pathlib import Path

from curio._cli import parse_config
from curio._io import atomic_write_json, atomic_write_text
from curio.experiments import ConsolidationSetting, tune_consolidation


@dataclasses.dataclass
class TuneConsolidationConfig:
    """Settings of the consolidation tuning.

    Attributes:
        run: a finished run folder of curiosity_collect.py (made with tuning seeds, e.g. --seed-offset 100).
        settings: consolidation settings to try, EPOCHS:LR:LR_DECAY:HOLDOUT[:MIN_PUSHES] each (none is always added; MIN_PUSHES: regions with fewer pushes keep their models, default 1).
        methods: the run's methods to tune on (default: all of them).
        workers: processes (default: all cores).
        resamples: bootstrap resamples of the paired intervals.
        progress: show a progress bar.
    """

    run: str = "runs/tune_paper"
    settings: tuple[str, ...] = ("150:0.03:0.99:0", "150:0.03:0.99:0.2", "100:0.01:0.98:0.2")
    methods: tuple[str, ...] = ()
    workers: int | None = None
    resamples: int = 10_000
    progress: bool = True


def _fmt(entry: dict, key: str) -> str:
    p = entry.get(key)
    if p is None:
        return ""
    star = " *" if p["ci_excludes_zero"] else ""
    return f"{p['mean_difference']:+.5f} [{p['ci_low']:+.5f}, {p['ci_high']:+.5f}]{star}, {p['reference_wins']}/{p['n']}"


def main(argv: list[str] | None = None) -> None:
    cfg = parse_config(TuneConsolidationConfig, argv, description=__doc__.split("\n")[0])
    try:
        settings = [ConsolidationSetting.parse(s) for s in cfg.settings]
        result = tune_consolidation(cfg.run, settings, methods=list(cfg.methods) or None, workers=cfg.workers,
                                    resamples=cfg.resamples, progress=cfg.progress)
    except (OSError, ValueError) as e:
        sys.exit(f"tune_consolidation.py: error: {e}")
    out = Path(cfg.run)
    atomic_write_json(out / "consolidation_tuning.json", result)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=["method", "seed", "setting", "heldout_avg_sse", "avg_sse"])
    writer.writeheader()
    writer.writerows(sorted(result["rows"], key=lambda r: (r["method"], r["setting"], r["seed"])))
    atomic_write_text(out / "consolidation_tuning.csv", buf.getvalue())
    print(f"consolidation on {result['scenario']} seeds {result['seeds']} (positive difference: the setting beats none; "
          "* the 95% CI excludes 0; wins: seeds where it is better)")
    print("| method | setting | held-out | vs none | D_0 u D_1 | vs none |")
    print("| --- | --- | ---: | --- | ---: | --- |")
    for method, per in result["summary"].items():
        for name, e in per.items():
            print(f"| {method} | {name} | {e['heldout_avg_sse']:.5f} | {_fmt(e, 'heldout_vs_none')} | {e['avg_sse']:.5f} | "
                  f"{_fmt(e, 'd0_d1_vs_none')} |")
    print(f"-> {out / 'consolidation_tuning.json'}, {out / 'consolidation_tuning.csv'}")


if __name__ == "__main__":
    main(sys.argv[1:])
