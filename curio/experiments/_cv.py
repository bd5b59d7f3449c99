"""The offline experiment of the paper's section 5: data, cross-validation per size, outputs.

:func:`run_cv_experiment` is what ``scripts/train_world_model.py`` runs. It
writes to ``out``:

- ``curves/size{n}_fold{k}.csv``: the learning curve of every fold;
- ``logs/``: the same metrics through a torchrl logger (CSV, TensorBoard, W&B or MLflow);
- ``cv_summary.json``: ``{"sizes": {"100": {"mean_sse", "std_sse", "folds", ..}}, "config": {..}, "best_model": {..}}``;
- ``fig4_sse_vs_size.png``: Avg SSE (mean, std) against dataset size;
- ``fig8_flip.png`` / ``fig9_slide.png``: one-step and open-loop predictions of a
  flip and a slide from the best model's held-out fold;
- ``best_model.pt``: the checkpoint of the best fold at the largest size;
- ``machine.json``: the machine that made them (CPU, vector extensions, library versions, LSTM kernel flags).
"""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import torch
from tensordict import TensorDictBase

from curio._io import atomic_write, atomic_write_text
from curio.experiments._metrics import LOGGERS, stream_logger
from curio._machine import record_machine
from curio.envs import classify_outcomes, collect_dataset, load_dataset
from curio.experiments._cv_plots import plot_polyflap_prediction, plot_sse_vs_size
from curio.world_models import (
    cross_validate,
    evaluate_one_step,
    evaluate_open_loop,
    make_synthetic_pushes,
    make_train_config,
    save_checkpoint,
    synthetic_classify_outcomes,
)


__all__ = ["load_or_collect_pushes", "make_logger", "run_cv_experiment"]


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    def write(tmp: str) -> None:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["epoch"])
            w.writeheader()
            w.writerows(rows)

    atomic_write(path, write)


def load_or_collect_pushes(
    n: int,
    *,
    data: str | os.PathLike | None = None,
    synthetic: bool = False,
    seed: int = 0,
    progress: bool = True,
) -> TensorDictBase:
    """At least ``n`` pushes: synthetic, loaded from ``data``, or collected (and saved to ``data``).

    A dataset folder that exists is loaded with :func:`curio.envs.load_dataset`
    and must hold at least ``n`` pushes; a missing one is collected with
    :func:`curio.envs.collect_dataset` and written there.
    """
    if synthetic:
        return make_synthetic_pushes(n, seed=seed)

    if data is not None and Path(data).exists():
        pushes = load_dataset(data)
        if pushes.batch_size[0] < n:
            raise ValueError(f"data={str(data)!r} holds {pushes.batch_size[0]} pushes, but the largest size needs {n}")
        return pushes
    return collect_dataset(n, seed=seed, out=data, progress=progress)


def make_logger(kind: str, out: str | os.PathLike, exp_name: str = "logs"):
    """A torchrl logger writing under ``out``: one of :data:`curio.experiments._metrics.LOGGERS` (``"none"``: None).

    Raises:
        ValueError: ``kind`` is not one of them.
        ImportError: its package (tensorboard, wandb, mlflow) is not installed.
    """
    try:
        return stream_logger(kind, out, exp_name)
    except ValueError:
        raise ValueError(f"make_logger: kind must be one of {list(LOGGERS)}, got {kind!r}") from None


def _pick(labels: Sequence[str], wanted: str) -> int | None:
    for i, lab in enumerate(labels):
        if lab == wanted:
            return i
    return None


def run_cv_experiment(
    *,
    sizes: Sequence[int] = (100, 200, 500),
    folds: int = 10,
    out: str | os.PathLike = "runs/world_model",
    data: str | os.PathLike | None = None,
    synthetic: bool = False,
    preset: str = "default",
    seed: int = 0,
    logger: str = "csv",
    progress: bool = True,
    figures: bool = True,
    device: str | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Cross-validates the world model for each dataset size and writes the outputs.

    Args:
        sizes: dataset sizes (the first ``n`` pushes of the data for each).
        folds: folds per size.
        out: output folder.
        data: dataset folder (loaded if it exists, else collected into it).
        synthetic: use :func:`make_synthetic_pushes` instead of the simulator.
        preset: training preset (``"default"`` or ``"paper"``).
        seed: seed of the data, the folds, the initial weights and the shuffles.
        logger: ``"csv"``, ``"tensorboard"``, ``"wandb"``, ``"mlflow"`` or ``"none"``.
        progress: progress bars.
        figures: write the figures.
        device: where the models train and are evaluated (``None``: the default device).
        **overrides: :class:`TrainConfig` fields to replace (``None`` values ignored).

    Returns:
        the summary written to ``cv_summary.json``.
    """
    sizes = sorted({int(s) for s in sizes})
    if not sizes or sizes[0] < folds:
        raise ValueError(f"run_cv_experiment: every size must be >= folds ({folds}), got sizes {sizes}")
    config = make_train_config(preset, **{k: v for k, v in overrides.items() if v is not None})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record_machine(out, resumed=False)
    t0 = time.perf_counter()
    pushes = load_or_collect_pushes(max(sizes), data=data, synthetic=synthetic, seed=seed, progress=progress)
    t_data = time.perf_counter() - t0
    log = make_logger(logger, out)
    g = torch.Generator().manual_seed(seed)
    results = {}
    summary: dict[str, Any] = {"sizes": {}}
    for n in sizes:
        res = cross_validate(pushes[:n], folds, config, generator=g, logger=log, log_prefix=f"size{n}_", progress=progress, device=device)
        results[n] = res
        summary["sizes"][str(n)] = res.summary()
        for k in range(folds):
            _write_csv(out / "curves" / f"size{n}_fold{k}.csv", res.fit.curve(k))
    t_train = time.perf_counter() - t0 - t_data
    n_best = max(sizes)
    best = results[n_best]
    k = best.best_fold
    model = best.model.member(k)
    test = pushes[:n_best][best.test_index[k]]
    classify: Callable = synthetic_classify_outcomes if synthetic else classify_outcomes
    one_step = evaluate_one_step(model, test)
    open_loop = evaluate_open_loop(model, test, classify=classify)
    # every fold's open-loop affordance accuracy on its own held-out fold (all held out)
    fold_acc, fold_pos, fold_ang, fold_ratio = [], [], [], []
    for j in range(folds):
        member, held_out = best.model.member(j), pushes[:n_best][best.test_index[j]]
        ol = evaluate_open_loop(member, held_out, classify=classify)
        fold_acc.append(ol["affordance_accuracy"])
        fold_pos.append(ol["final_position_mm"])
        fold_ang.append(ol["final_angle_deg"])
        fold_ratio.append(evaluate_one_step(member, held_out)["ratio_to_baseline"])
    best_info = {
        "size": n_best,
        "fold": k,
        "one_step": one_step,
        "open_loop": {kk: v for kk, v in open_loop.items() if kk in ("final_position_mm", "final_angle_deg", "affordance_accuracy")},
        "open_loop_affordance_accuracy_all_folds": sum(fold_acc) / len(fold_acc),
        "all_folds": {
            "open_loop_affordance_accuracy": sum(fold_acc) / len(fold_acc),
            "open_loop_final_position_mm": sum(fold_pos) / len(fold_pos),
            "open_loop_final_angle_deg": sum(fold_ang) / len(fold_ang),
            "one_step_ratio_to_baseline": sum(fold_ratio) / len(fold_ratio),
        },
    }
    summary["best_model"] = best_info
    summary["config"] = {
        "train": config.to_dict(),
        "preset": preset,
        "folds": folds,
        "seed": seed,
        "synthetic": synthetic,
        "data": None if data is None else str(data),
        "model": model.config(),
    }
    summary["timing_s"] = {"data": t_data, "cross_validation": t_train}
    save_checkpoint(model, out / "best_model.pt", extra={"train": config.to_dict(), **{kk: v for kk, v in best_info.items() if kk != "one_step"}, "one_step": one_step})
    if figures:
        plot_sse_vs_size(summary, out / "fig4_sse_vs_size.png")
        labels = open_loop["true_labels"]
        with torch.no_grad():
            x, _ = model.training_pairs(test)
            one = model.features.denormalize("polyflap", model.forward_features(x)[0])
        forecast = open_loop["forecast"]
        _, e, p = (t.cpu() for t in model.trajectory_tensors(test))
        one, forecast = one.cpu(), forecast.cpu()
        for name, fig in (("flip", "fig8_flip.png"), ("slide", "fig9_slide.png")):
            i = _pick(labels, name)
            if i is None:
                continue
            plot_polyflap_prediction(
                p[i],
                {"one-step": one[i], "open-loop": forecast[i, 1:]},
                out / fig,
                title=f"{name} (held-out push {int(best.test_index[k][i])})",
                effector=e[i],
            )
    summary["timing_s"]["total"] = time.perf_counter() - t0
    atomic_write_text(out / "cv_summary.json", json.dumps(summary, indent=2))
    return summary
