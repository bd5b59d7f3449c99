"""Figures of the curiosity experiment: Figs. 5-7, the partition, Figs. 8-9 for the ensemble."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import torch
from matplotlib.figure import Figure

from curio._checks import is_int
from curio._io import atomic_write
from curio.envs import classify_outcomes
from curio.experiments._cv_plots import plot_polyflap_prediction

__all__ = ["sliding_frequency", "plot_start_position_frequency", "plot_region_frequency", "plot_region_progress",
           "plot_partition", "write_figures"]

_GROUPS = {f"{side}-{level}": [o + 3 * i + j for j in range(3)]
           for o, side in ((1, "front"), (10, "back")) for i, level in enumerate(("down", "centre", "up"))}


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    """Write a PNG atomically (a plain :class:`~matplotlib.figure.Figure`: no pyplot, no backend chosen)."""
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"))


def sliding_frequency(flags: Sequence[bool], window: int = 20) -> torch.Tensor:
    """Share of True among the last ``window`` entries at each step (shorter at the start).

    Examples:
        >>> sliding_frequency([1, 0, 1, 1], window=2).tolist()
        [1.0, 0.5, 0.5, 1.0]
    """
    if not is_int(window) or window < 1:
        raise ValueError(f"sliding_frequency: window must be an int >= 1, got {window!r}")
    x = torch.tensor([float(f) for f in flags])
    c = torch.cat([torch.zeros(1), x.cumsum(0)])
    idx = torch.arange(1, len(x) + 1)
    lo = (idx - window).clamp(min=0)
    return (c[idx] - c[lo]) / (idx - lo)


def plot_start_position_frequency(history: Sequence[dict], d0_positions: Sequence[int], path, *, window: int = 20) -> Path:
    """Fig. 5: how often each set of start positions is chosen, over a sliding window."""
    positions = [h["position"] for h in history]
    fig = Figure(figsize=(8, 6))
    top, bottom = fig.subplots(2, 1, sharex=True)
    old = set(d0_positions)
    top.plot(sliding_frequency([p in old for p in positions], window), label=f"D_0 positions {sorted(old)}")
    top.plot(sliding_frequency([p not in old for p in positions], window), label="new positions")
    top.set_ylabel(f"share of the last {window} pushes")
    top.legend(fontsize=8)
    top.set_title("Fig. 5: frequency of start-position sets in the active loop")
    for name, group in _GROUPS.items():
        bottom.plot(sliding_frequency([p in group for p in positions], window), label=f"{name} {group}")
    bottom.set_xlabel("iteration (pushes)")
    bottom.set_ylabel(f"share of the last {window} pushes")
    bottom.legend(fontsize=7, ncol=3)
    return _save(fig, path)


def plot_region_frequency(history: Sequence[dict], in_region: Sequence[bool], region: int, path, *, window: int = 20) -> Path:
    """Fig. 6: how often the pushes fall in one (final) region, over a sliding window."""
    fig = Figure(figsize=(8, 3.2))
    ax = fig.subplots()
    ax.plot(sliding_frequency(in_region, window), color="C3")
    ax.set_xlabel("iteration (pushes)")
    ax.set_ylabel(f"share of the last {window} pushes")
    ax.set_title(f"Fig. 6: frequency of actions in region {region}")
    return _save(fig, path)


def plot_region_progress(errors: Sequence[float], progress: Sequence[float], region: int, path) -> Path:
    """Fig. 7: a region's error and learning progress over its samples (inherited history included)."""
    fig = Figure(figsize=(8, 3.6))
    ax = fig.subplots()
    ax.plot(errors, color="C0", label="error E (normalised)")
    ax.set_yscale("log")
    ax.set_xlabel("sample of the region (pushes, its ancestors' first)")
    ax.set_ylabel("error E (normalised units)", color="C0")
    ax2 = ax.twinx()
    ax2.plot(progress, color="C1", label="learning progress L")
    ax2.set_ylabel("learning progress L (error units)", color="C1")
    ax2.set_yscale("symlog", linthresh=1e-3)
    ax.set_title(f"Fig. 7: error and learning progress of region {region}")
    return _save(fig, path)


def plot_partition(panels: dict[str, tuple[Sequence[dict], Sequence[int]]], path) -> Path:
    """The command space as the loops partitioned it: each push by start position and theta, coloured by region.

    Regions are told apart by colour and marker together (20 colours times 4
    markers) and by their id, written at the middle of each region's pushes.
    """
    fig = Figure(figsize=(6 * len(panels), 4.6))
    axes = fig.subplots(1, len(panels), squeeze=False)
    cmap, markers = matplotlib.colormaps["tab20"], "o^sD"
    for ax, (name, (history, regions)) in zip(axes[0], panels.items()):
        pos = torch.tensor([h["position"] for h in history], dtype=torch.float64)
        theta = torch.tensor([h["theta_deg"] for h in history])
        jitter = (torch.arange(len(pos)) % 7 - 3) * 0.06
        ids = sorted(set(regions))
        reg = torch.tensor(list(regions))
        x = pos + jitter
        for i, r in enumerate(ids):
            mask = reg == r
            ax.scatter(x[mask], theta[mask], color=cmap(i % 20), marker=markers[(i // 20) % 4], s=12)
            ax.annotate(str(r), (float(x[mask].median()), float(theta[mask].median())), fontsize=7, ha="center",
                        va="center", bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": cmap(i % 20), "alpha": 0.8})
        ax.set_xticks(range(1, 19))
        ax.set_xlabel("start position (1-9 front, 10-18 back)")
        ax.set_ylabel("theta (degrees)")
        ax.set_title(f"{name}: {len(ids)} regions (label: region id)")
        ax.axvline(9.5, color="grey", lw=0.8)
    fig.suptitle("Partition of the command space (colour and marker: final region)")
    return _save(fig, path)


def write_figures(cfg, out: Path, models: dict, data: dict, results: dict, learners: dict) -> list[Path]:
    """All figures of the experiment, from its first seed."""

    paths: list[Path] = []
    seed = min(s for _, s in results)
    method = "active" if "active" in cfg.methods else cfg.methods[0]
    history = results[(method, seed)]["history"]
    learner = learners[(method, seed)]
    paths.append(plot_start_position_frequency(history, cfg.d0_positions, out / "fig5_start_position_frequency.png"))
    space, iac = learner.space, learner.iac
    commands = torch.stack([space.encode(h["position"], h["theta_deg"]) for h in history])
    final = iac.regions_of(commands).tolist()
    # The region whose learning progress peaked highest, among those with samples.
    leaves = [r for r in iac.regions if r.n_samples > 0]
    best = max(leaves, key=lambda r: max(r.lp_history) if r.lp_history else float("-inf"))
    paths.append(plot_region_frequency(history, [f == best.id for f in final], best.id, out / "fig6_region_frequency.png"))
    paths.append(plot_region_progress(list(best.errors), list(best.lp_history), best.id, out / "fig7_region_progress.png"))
    panels: dict[str, tuple[Any, Any]] = {}
    for m in cfg.methods:
        if m == "random":
            continue
        h = results[(m, seed)]["history"]
        lr = learners[(m, seed)]
        cm = torch.stack([lr.space.encode(x["position"], x["theta_deg"]) for x in h])
        panels[m] = (h, lr.iac.regions_of(cm).tolist())
    if panels:
        paths.append(plot_partition(panels, out / "partition.png"))
    test = data[seed]["test"]
    labels = classify_outcomes(test)
    ensemble = learner.ensemble()
    for label, fig_name in (("flip", "fig8_flip_ensemble.png"), ("slide", "fig9_slide_ensemble.png")):
        if label not in labels:
            continue
        i = labels.index(label)
        push = test[i : i + 1]
        one_step = ensemble.predict(push)[0, :-1]
        open_loop = ensemble.open_loop_forecast(push)[0, 1:]
        true = push.get(("next", "polyflap_pose"))[0]
        paths.append(plot_polyflap_prediction(true, {"one-step": one_step, "open-loop": open_loop}, out / fig_name,
                                              title=f"{label} (held-out push {i}), active ensemble region {int(ensemble.regions_of(push)[0])}",
                                              effector=push.get(("next", "effector_pose"))[0]))
    return paths
