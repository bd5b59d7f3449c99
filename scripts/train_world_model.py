#!/usr/bin/env python
"""Cross-validate the LSTM world model over dataset sizes (the paper's section 5, Fig. 4).

Examples:
    python scripts/train_world_model.py --sizes 100 200 500 --folds 10 --out runs/wm --data data/pushes500
    python scripts/train_world_model.py --sizes 20 40 --folds 2 --max-epochs 3 --synthetic --out /tmp/wm

Callable as a function too: ``main(["--synthetic", ...])`` or ``run(TrainWorldModelConfig(...))``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any, Sequence

import torch


@dataclasses.dataclass
class TrainWorldModelConfig:
    """Settings of one cross-validation run (every field is a command-line option)."""

    sizes: list[int] = dataclasses.field(default_factory=lambda: [100, 200, 500], metadata={"help": "dataset sizes to cross-validate"})
    folds: int = dataclasses.field(default=10, metadata={"help": "folds per dataset size"})
    out: str = dataclasses.field(default="runs/world_model", metadata={"help": "output folder"})
    data: str | None = dataclasses.field(default=None, metadata={"help": "dataset folder: loaded if it exists, else collected into it"})
    synthetic: bool = dataclasses.field(default=False, metadata={"help": "use the toy analytic pushes instead of MuJoCo"})
    preset: str = dataclasses.field(default="default", metadata={"help": "training preset: default or paper"})
    max_epochs: int | None = dataclasses.field(default=None, metadata={"help": "cap on epochs (default: the preset's)"})
    patience: int | None = dataclasses.field(default=None, metadata={"help": "epochs without a new best before stopping (paper 20, code 50)"})
    batch_size: int | None = dataclasses.field(default=None, metadata={"help": "sequences per update (default: the preset's)"})
    lr: float | None = dataclasses.field(default=None, metadata={"help": "learning rate (default: the preset's)"})
    normalization: str | None = dataclasses.field(default=None, metadata={"help": "standard (paper) or minmax (code)"})
    hidden_size: int | None = dataclasses.field(default=None, metadata={"help": "LSTM memory blocks (default: the preset's)"})
    open_loop_weight: float | None = dataclasses.field(default=None, metadata={"help": "weight of the free-running training loss (default: the preset's; 0: teacher forcing only)"})
    lr_decay: float | None = dataclasses.field(default=None, metadata={"help": "learning-rate factor per epoch (default: the preset's)"})
    seed: int = dataclasses.field(default=0, metadata={"help": "seed of data, folds, weights and shuffles"})
    logger: str = dataclasses.field(default="csv", metadata={"help": "metrics logger: csv, tensorboard or none"})
    threads: int = dataclasses.field(default=1, metadata={"help": "torch CPU threads"})
    no_progress: bool = dataclasses.field(default=False, metadata={"help": "hide progress bars"})
    no_figures: bool = dataclasses.field(default=False, metadata={"help": "skip the figures"})


def build_parser() -> argparse.ArgumentParser:
    """An argparse parser with one option per :class:`TrainWorldModelConfig` field."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    defaults = TrainWorldModelConfig()
    for f in dataclasses.fields(TrainWorldModelConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        help_ = f.metadata.get("help", "")
        if f.type in ("bool", bool):
            parser.add_argument(flag, action="store_true", help=help_)
        elif f.name == "sizes":
            parser.add_argument(flag, type=int, nargs="+", default=default, help=f"{help_} (default {default})")
        else:
            kind = {"int": int, "int | None": int, "float | None": float}.get(str(f.type), str)
            parser.add_argument(flag, type=kind, default=default, help=f"{help_} (default {default})")
    return parser


def run(config: TrainWorldModelConfig) -> dict[str, Any]:
    """Runs the experiment of ``config``; returns the summary that is also written to ``cv_summary.json``."""
    from curio.world_models import run_cv_experiment

    torch.set_num_threads(config.threads)
    return run_cv_experiment(
        sizes=config.sizes,
        folds=config.folds,
        out=config.out,
        data=config.data,
        synthetic=config.synthetic,
        preset=config.preset,
        seed=config.seed,
        logger=config.logger,
        progress=not config.no_progress,
        figures=not config.no_figures,
        max_epochs=config.max_epochs,
        patience=config.patience,
        batch_size=config.batch_size,
        lr=config.lr,
        normalization=config.normalization,
        hidden_size=config.hidden_size,
        open_loop_weight=config.open_loop_weight,
        lr_decay=config.lr_decay,
    )


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Parses ``argv``, runs, prints the per-size errors."""
    args = build_parser().parse_args(argv)
    summary = run(TrainWorldModelConfig(**vars(args)))
    for n, s in summary["sizes"].items():
        print(f"size {n:>5}: Avg SSE {s['mean_sse']:.5f} +- {s['std_sse']:.5f} over {len(s['folds'])} folds")
    print(json.dumps({"best_model": summary["best_model"], "timing_s": summary["timing_s"]}, indent=2))
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
