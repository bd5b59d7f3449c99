#!/usr/bin/env python
"""Cross-validate the LSTM world model over dataset sizes (the paper's section 5, Fig. 4).

Examples:
    python scripts/train_world_model.py --sizes 100 200 500 --folds 10 --out runs/wm --data data/pushes500
    python scripts/train_world_model.py --sizes 20 40 --folds 2 --max-epochs 3 --synthetic --out /tmp/wm

Callable as a function too: ``main(["--synthetic", ...])`` or ``run(TrainWorldModelConfig(...))``.

--config FILE reads the settings from a TOML, YAML or JSON file (sections data,
training, run, or flat); flags override it. A run folder's run.json is such a
file: ``--config OLD/run.json --out NEW`` runs it again.

OUT is this run's alone: a folder that holds a run (finished or not) is refused
without --overwrite, and --overwrite replaces only a run folder that curio wrote
(its run.json says so), all at once, so old fold curves never mix with new ones.
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ["MUJOCO_GL"] = "egl"  # headless: dm_control would otherwise try GLFW (set before curio.envs loads it)

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import torch

import curio
from curio._checks import is_int
from curio._cli import check_fields, parse_config
from curio._io import fresh_dir, read_json_marker
from curio.experiments import run_cv_experiment
from curio.experiments._metrics import check_logger
from curio.world_models import set_kernel_threads

RUN_FORMAT = "curio.world_model_cv_run"


@dataclasses.dataclass
class TrainWorldModelConfig:
    """Settings of one cross-validation run (every field is a command-line option).

    Attributes:
        sizes: dataset sizes to cross-validate.
        folds: folds per dataset size.
        out: output folder.
        data: dataset folder: loaded if it exists, else collected into it.
        synthetic: use the toy analytic pushes instead of MuJoCo.
        preset: training preset: default or paper.
        max_epochs: cap on epochs (default: the preset's).
        patience: epochs without a new best before stopping (paper 20, code 50).
        batch_size: sequences per update (default: the preset's).
        lr: learning rate (default: the preset's).
        normalization: standard (paper) or minmax (code).
        hidden_size: LSTM memory blocks (default: the preset's).
        open_loop_weight: weight of the free-running training loss (default: the
            preset's; 0: teacher forcing only).
        lr_decay: learning-rate factor per epoch (default: the preset's).
        seed: seed of data, folds, weights and shuffles.
        logger: metrics logger: csv, tensorboard, wandb, mlflow (each when installed) or none.
        threads: torch CPU threads.
        kernel_threads: threads of the native kernel over the folds trained as one
            stack (default: the cores this process may use, at most 8).
        device: where the models train: cpu, cuda, cuda:1, ...
        backend: the LSTM backend: auto (native kernel on the CPU where built), torch or native.
        progress: show progress bars.
        figures: write the figures.
        overwrite: replace the run in OUT (only a run folder that curio wrote).
    """

    GROUPS = {"data": ("sizes", "folds", "data", "synthetic", "seed"),
              "training": ("preset", "max_epochs", "patience", "batch_size", "lr", "normalization", "hidden_size",
                           "open_loop_weight", "lr_decay", "backend"),
              "run": ("out", "logger", "threads", "kernel_threads", "device", "progress", "figures", "overwrite")}

    sizes: list[int] = dataclasses.field(default_factory=lambda: [100, 200, 500])
    folds: int = 10
    out: str = "runs/world_model"
    data: str | None = None
    synthetic: bool = False
    preset: str = "default"
    max_epochs: int | None = None
    patience: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    normalization: str | None = None
    hidden_size: int | None = None
    open_loop_weight: float | None = None
    lr_decay: float | None = None
    seed: int = 0
    logger: str = "csv"
    threads: int = 1
    kernel_threads: int | None = None
    device: str = "cpu"
    backend: str = "auto"
    progress: bool = True
    figures: bool = True
    overwrite: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.sizes, (str, bytes)) or not isinstance(self.sizes, (list, tuple)) or not self.sizes:
            raise ValueError(f"--sizes must be one or more ints >= 1, got {self.sizes!r}")
        if not all(is_int(n) and n >= 1 for n in self.sizes):
            raise ValueError(f"--sizes must be ints >= 1, got {list(self.sizes)!r}")
        check_fields(self, {
            "folds": "int>=2", "out": "str", "data": "?str", "synthetic": "bool", "preset": "choice:default|paper",
            "max_epochs": "?int>=1", "patience": "?int>=1", "batch_size": "?int>=1", "lr": "?num>0",
            "normalization": "?choice:standard|minmax", "hidden_size": "?int>=1", "open_loop_weight": "?num>=0",
            "lr_decay": "?frac", "seed": "int>=0", "logger": "choice:csv|tensorboard|wandb|mlflow|none", "threads": "int>=1",
            "kernel_threads": "?int>=1", "progress": "bool", "figures": "bool", "overwrite": "bool",
            "device": "str", "backend": "choice:auto|torch|native",
        })
        check_logger(self.logger)  # its package installed (ImportError before anything is written)
        if min(self.sizes) < self.folds:
            raise ValueError(f"--sizes must all be >= --folds ({self.folds}), got {list(self.sizes)}")
        if self.data is not None and self.overwrite and Path(self.data).resolve().is_relative_to(Path(self.out).resolve()):
            raise ValueError(f"--data {self.data!r} lies inside --out {self.out!r}, which --overwrite would remove")


def _is_run(path: Path) -> bool:
    """Whether ``path`` is a run folder this script wrote (run.json, or the cv_summary.json of an older curio)."""
    if read_json_marker(path / "run.json", RUN_FORMAT, max_bytes=None) is not None:
        return True
    try:
        summary = json.loads((path / "cv_summary.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(summary, dict) and {"sizes", "config"} <= set(summary)


def run(config: TrainWorldModelConfig) -> dict[str, Any]:
    """Runs the experiment of ``config``; returns the summary that is also written to ``cv_summary.json``."""
    fresh_dir(config.out, "run.json", {"format": RUN_FORMAT, "curio_version": curio.__version__,
                                       "config": dataclasses.asdict(config)},
              overwrite=config.overwrite, ours=_is_run, what="world-model run")
    torch.set_num_threads(config.threads)
    set_kernel_threads(config.kernel_threads)
    return run_cv_experiment(
        sizes=config.sizes,
        folds=config.folds,
        out=config.out,
        data=config.data,
        synthetic=config.synthetic,
        preset=config.preset,
        seed=config.seed,
        logger=config.logger,
        progress=config.progress,
        figures=config.figures,
        max_epochs=config.max_epochs,
        patience=config.patience,
        batch_size=config.batch_size,
        lr=config.lr,
        normalization=config.normalization,
        hidden_size=config.hidden_size,
        open_loop_weight=config.open_loop_weight,
        lr_decay=config.lr_decay,
        device=config.device,
        backend=config.backend,
    )


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Parses ``argv``, runs, prints the per-size errors."""
    try:
        config = parse_config(TrainWorldModelConfig, argv, description=__doc__.splitlines()[1])
        summary = run(config)
    except (OSError, ValueError, TypeError, ImportError) as e:
        sys.exit(f"train_world_model.py: error: {e}")
    for n, s in summary["sizes"].items():
        print(f"size {n:>5}: Avg SSE {s['mean_sse']:.5f} +- {s['std_sse']:.5f} over {len(s['folds'])} folds")
    print(json.dumps({"best_model": summary["best_model"], "timing_s": summary["timing_s"]}, indent=2))
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
