"""Figures: Avg SSE against dataset size (the paper's Fig. 4) and predicted polyflaps (Figs. 8-9)."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping

import matplotlib
import numpy as np
import torch
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from curio._io import atomic_write

__all__ = ["plot_sse_vs_size", "polyflap_corners", "plot_polyflap_prediction", "euler_to_matrix"]


def _save(fig: Figure, path: str | os.PathLike) -> Path:
    """Write a PNG atomically (a plain :class:`~matplotlib.figure.Figure`: no pyplot, no backend chosen)."""
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png"))


def plot_sse_vs_size(summary: Mapping[str, Any], path: str | os.PathLike, *, title: str | None = None) -> Path:
    """Avg SSE (mean and std over folds) against dataset size, as the paper's Fig. 4.

    Args:
        summary: ``{"sizes": {"100": {"mean_sse": .., "std_sse": .., "folds": [..]}, ..}}``.
        path: the PNG to write.
        title: figure title.

    Examples:
        >>> import tempfile, os
        >>> s = {"sizes": {"100": {"mean_sse": 0.5, "std_sse": 0.1, "folds": [0.4, 0.6]},
        ...                "200": {"mean_sse": 0.3, "std_sse": 0.05, "folds": [0.25, 0.35]}}}
        >>> plot_sse_vs_size(s, os.path.join(tempfile.mkdtemp(), "f.png")).suffix
        '.png'
    """
    sizes = summary.get("sizes") if isinstance(summary, Mapping) else None
    if not sizes:
        raise ValueError("plot_sse_vs_size: summary must hold a non-empty 'sizes' mapping")
    keys = sorted(sizes, key=int)
    n = [int(k) for k in keys]
    mean = [sizes[k]["mean_sse"] for k in keys]
    std = [sizes[k]["std_sse"] for k in keys]
    fig = Figure(figsize=(5, 3.6))
    ax = fig.subplots()
    ax.errorbar(n, mean, yerr=std, marker="o", capsize=4, label="mean over folds (± std)")
    for x, k in zip(n, keys):
        folds = sizes[k].get("folds", [])
        ax.scatter([x] * len(folds), folds, s=8, color="grey", alpha=0.6)
    ax.set_xlabel("sequences in the dataset (pushes)")
    ax.set_ylabel("Avg SSE on the test fold (normalised units)")
    ax.set_xticks(n)
    ax.set_title(title or "Test error against dataset size (Fig. 4)")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def euler_to_matrix(angles: torch.Tensor, convention: str = "zxy") -> torch.Tensor:
    """Rotation matrices ``[.., 3, 3]`` from angles ``(rx, ry, rz)`` ``[.., 3]`` (radians; a NaN angle gives NaN entries).

    ``"zxy"`` (curio.envs' convention): ``R = Rz Rx Ry``; ``"xyz"``: ``R = Rz Ry Rx``.

    Examples:
        >>> (euler_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2])).round() + 0.0).tolist()[0]
        [0.0, -1.0, 0.0]
    """
    if convention not in ("zxy", "xyz"):
        raise ValueError(f"euler_to_matrix: convention must be 'zxy' or 'xyz', got {convention!r}")
    if not isinstance(angles, torch.Tensor) or not angles.is_floating_point() or angles.ndim < 1 or angles.shape[-1] != 3:
        raise ValueError("euler_to_matrix: angles must be a floating tensor [.., 3] (rx, ry, rz), got "
                         f"{tuple(angles.shape) if isinstance(angles, torch.Tensor) else type(angles).__name__}"
                         f"{' of ' + str(angles.dtype) if isinstance(angles, torch.Tensor) else ''}")
    rx, ry, rz = angles.unbind(-1)
    cx, sx, cy, sy, cz, sz = rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin()
    one, zero = torch.ones_like(rx), torch.zeros_like(rx)
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).view(*rx.shape, 3, 3)
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).view(*rx.shape, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).view(*rx.shape, 3, 3)
    return Rz @ Rx @ Ry if convention == "zxy" else Rz @ Ry @ Rx


def polyflap_corners(
    pose: torch.Tensor,
    *,
    lying_length: float = 0.1,
    standing_height: float = 0.1,
    width: float = 0.1,
    fold_angle_deg: float = 90.0,
) -> torch.Tensor:
    """World corners ``[.., 2, 4, 3]`` of the two flaps (lying, standing) at poses ``[.., 6]``.

    The body frame follows ``curio.envs``: origin at the middle of the fold line on
    the table, x along the lying flap, y along the fold.
    """
    for name, v in (("lying_length", lying_length), ("standing_height", standing_height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"polyflap_corners: {name} must be a finite number > 0, got {v!r}")
    if isinstance(fold_angle_deg, bool) or not isinstance(fold_angle_deg, (int, float)) or not 0 < fold_angle_deg < 180:
        raise ValueError(f"polyflap_corners: fold_angle_deg must be a number in (0, 180), got {fold_angle_deg!r}")
    if not isinstance(pose, torch.Tensor) or not pose.is_floating_point() or pose.ndim < 1 or pose.shape[-1] != 6:
        raise ValueError("polyflap_corners: pose must be a floating tensor [.., 6] (position, Euler angles), got "
                         f"{tuple(pose.shape) if isinstance(pose, torch.Tensor) else type(pose).__name__}")
    w = width / 2
    a = math.radians(fold_angle_deg)
    u = (math.cos(a), 0.0, math.sin(a))
    lying = [(0, -w, 0), (lying_length, -w, 0), (lying_length, w, 0), (0, w, 0)]
    hx, hz = standing_height * u[0], standing_height * u[2]
    standing = [(0, -w, 0), (hx, -w, hz), (hx, w, hz), (0, w, 0)]
    local = torch.tensor([lying, standing], dtype=pose.dtype)  # [2, 4, 3]
    R = euler_to_matrix(pose[..., 3:])  # [.., 3, 3]
    world = torch.einsum("...ij,fkj->...fki", R, local) + pose[..., None, None, :3]
    return world


def plot_polyflap_prediction(
    true_poses: torch.Tensor,
    predicted: Mapping[str, torch.Tensor],
    path: str | os.PathLike,
    *,
    title: str = "",
    every: int = 15,
    effector: torch.Tensor | None = None,
) -> Path:
    """Draws the polyflap at predicted poses (first predicted blue, last red) against the true ones.

    One 3-D panel per entry of ``predicted`` (e.g. ``{"one-step": .., "open-loop": ..}``),
    each with the true polyflap as grey ghosts every ``every`` steps and the
    predictions as coloured ghosts shading from blue (first) to red (last).

    Args:
        true_poses: ``[T, 6]`` true polyflap poses.
        predicted: name -> ``[T', 6]`` predicted poses (the predicted steps only).
        path: the PNG to write.
        title: figure title.
        every: draw every ``every``-th pose (the first and last always).
        effector: optional ``[T, 6]`` effector path, drawn as a line.
    """
    if true_poses.dim() != 2 or true_poses.shape[-1] != 6:
        raise ValueError(f"plot_polyflap_prediction: true_poses must be [T, 6], got {tuple(true_poses.shape)}")
    if not predicted:
        raise ValueError("plot_polyflap_prediction: predicted must name at least one prediction")
    fig = Figure(figsize=(5 * len(predicted), 5.2))
    cmap = matplotlib.colormaps["coolwarm"]

    def steps(n: int) -> list[int]:
        return sorted(set(list(range(0, n, max(every, 1))) + [n - 1]))

    for i, (name, pred) in enumerate(predicted.items()):
        if pred.dim() != 2 or pred.shape[-1] != 6:
            raise ValueError(f"plot_polyflap_prediction: predicted[{name!r}] must be [T, 6], got {tuple(pred.shape)}")
        ax = fig.add_subplot(1, len(predicted), i + 1, projection="3d")
        pts = []
        for t in steps(true_poses.shape[0]):
            c = polyflap_corners(true_poses[t].double()).numpy()
            ax.add_collection3d(Poly3DCollection(list(c), facecolors="lightgrey", edgecolors="grey", alpha=0.25))
            pts.append(c.reshape(-1, 3))
        idx = steps(pred.shape[0])
        for j, t in enumerate(idx):
            c = polyflap_corners(pred[t].double()).numpy()
            col = cmap(j / max(len(idx) - 1, 1))
            ax.add_collection3d(Poly3DCollection(list(c), facecolors=col, edgecolors=col, alpha=0.35))
            pts.append(c.reshape(-1, 3))
        if effector is not None:
            e = effector[:, :3].double().numpy()
            ax.plot(e[:, 0], e[:, 1], e[:, 2], color="k", lw=1, label="effector")
            pts.append(e)
        allp = np.concatenate(pts)
        lo, hi = allp.min(0), allp.max(0)
        mid, half = (lo + hi) / 2, max((hi - lo).max() / 2, 0.05)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(0, 2 * half)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(name, pad=2)
    fig.suptitle(f"{title}\ngrey: true poses; predicted: blue (first) to red (last)" if title
                 else "grey: true poses; predicted: blue (first) to red (last)", y=0.99)
    fig.subplots_adjust(top=0.80, wspace=0.05)  # the panels' titles sit below the figure's title
    return _save(fig, path)
