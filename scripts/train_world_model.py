#!/usr/bin/env python
"""Cross-validate the LSTM world model over dataset sizes (the paper's section 5, Fig. 4).

Examples:
    python scripts/train_world_model.py --sizes 100 200 500 --folds 10 --out runs/wm --data data/pushes500
    python scripts/train_world_model.py --sizes 20 40 --folds 2 --max-epochs 3 --synthetic --out /tmp/wm

Callable as a function too: ``main(["--synthetic", ...])`` or ``run(TrainWorldModelConfig(...))``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any, Sequence

import torch

from curio._cli import parse_config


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
        logger: metrics logger: csv, tensorboard or none.
        threads: torch CPU threads.
        kernel_threads: threads of the native kernel over the folds trained as one
            stack (default: the cores this process may use, at most 8).
        device: where the models train: cpu, cuda, cuda:1, ...
        backend: the LSTM backend: auto (native kernel on the CPU where built), torch or native.
        progress: show progress bars.
        figures: write the figures.
    """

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


def run(config: TrainWorldModelConfig) -> dict[str, Any]:
    """Runs the experiment of ``config``; returns the summary that is also written to ``cv_summary.json``."""
    from curio.world_models import run_cv_experiment, set_kernel_threads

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
    summary = run(parse_config(TrainWorldModelConfig, argv, description=__doc__.splitlines()[1]))
    for n, s in summary["sizes"].items():
        print(f"size {n:>5}: Avg SSE {s['mean_sse']:.5f} +- {s['std_sse']:.5f} over {len(s['folds'])} folds")
    print(json.dumps({"best_model": summary["best_model"], "timing_s": summary["timing_s"]}, indent=2))
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
    sys.exit(0)
