"""What a push did to the polyflap: ``"slide"``, ``"flip"`` or ``"none"``.

The label is read off the polyflap's poses alone (6-D, the angle convention
of :mod:`curio.envs._kinematics`), comparing the last pose with the first:

- **flip**: the polyflap's up axis ends tilted by more than ``FLIP_TILT_DEG``
  (45 degrees) from where it started: it went over its fold (or an edge);
- **slide**: otherwise, if its fold point moved more than ``SLIDE_DISTANCE``
  (0.01 m) across the table or it turned by more than ``SLIDE_YAW_DEG``
  (10 degrees) about the vertical;
- **none**: neither (the push missed, or only nudged it).

The tilt of a pose with angles ``(rx, ry, rz)`` is ``acos(cos(rx) cos(ry))``:
the angle between the body's z axis and the world's.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from tensordict import TensorDictBase

__all__ = ["FLIP_TILT_DEG", "SLIDE_DISTANCE", "SLIDE_YAW_DEG", "OUTCOMES", "Outcome", "classify_outcome", "classify_outcomes"]

FLIP_TILT_DEG = 45.0  # degrees of tilt of the polyflap's up axis that make a flip
SLIDE_DISTANCE = 0.01  # m of horizontal travel that make a slide
SLIDE_YAW_DEG = 10.0  # degrees of turn about the vertical that make a slide
OUTCOMES: tuple[str, ...] = ("slide", "flip", "none")
Outcome = Literal["slide", "flip", "none"]


def _poses(trajectory: torch.Tensor | TensorDictBase, key) -> torch.Tensor:
    if isinstance(trajectory, TensorDictBase):
        poses = trajectory.get(key, None)
        if poses is None:
            raise ValueError(f"trajectory has no key {key!r}; pass polyflap poses [..., T, 6] or a trajectory with it")
    else:
        poses = torch.as_tensor(trajectory)
    if poses.ndim < 2 or poses.shape[-1] != 6 or poses.shape[-2] < 2:
        raise ValueError(f"polyflap poses must have shape [..., T, 6] with T >= 2, got {tuple(poses.shape)}")
    if not torch.isfinite(poses).all():
        raise ValueError("polyflap poses must be finite (found NaN or inf)")
    return poses


def classify_outcomes(
    trajectory: torch.Tensor | TensorDictBase, key=("next", "polyflap_pose")
) -> list[Outcome]:
    """Label a batch of pushes; ``trajectory`` is poses [N, T, 6] or a TensorDict [N, T].

    Examples:
        >>> import torch
        >>> still = torch.zeros(2, 10, 6)
        >>> slid = still.clone(); slid[1, -1, 0] = 0.05
        >>> classify_outcomes(slid)
        ['none', 'slide']
    """
    poses = _poses(trajectory, key)
    poses = poses.reshape(-1, *poses.shape[-2:]).double()
    first, last = poses[:, 0], poses[:, -1]
    # Tilt of the last pose relative to the first: compare up axes.
    def up(p: torch.Tensor) -> torch.Tensor:
        rx, ry, rz = p[:, 3], p[:, 4], p[:, 5]
        cx, sx, cy, sy, cz, sz = rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin()
        return torch.stack([cz * sy + sz * sx * cy, sz * sy - cz * sx * cy, cx * cy], dim=-1)

    cos_tilt = (up(first) * up(last)).sum(-1).clamp(-1.0, 1.0)
    flip = torch.arccos(cos_tilt) > math.radians(FLIP_TILT_DEG)
    moved = torch.linalg.vector_norm(last[:, :2] - first[:, :2], dim=-1) > SLIDE_DISTANCE
    turned = (last[:, 5] - first[:, 5]).abs() > math.radians(SLIDE_YAW_DEG)
    labels: list[Outcome] = []
    for f, s in zip(flip.tolist(), (moved | turned).tolist()):
        labels.append("flip" if f else ("slide" if s else "none"))
    return labels


def classify_outcome(trajectory: torch.Tensor | TensorDictBase, key=("next", "polyflap_pose")) -> Outcome:
    """Label one push: poses [T, 6] or a trajectory TensorDict [T].

    Examples:
        >>> import math, torch
        >>> poses = torch.zeros(30, 6)
        >>> poses[:, 4] = torch.linspace(0, -math.pi / 2, 30)  # tips over its fold
        >>> classify_outcome(poses)
        'flip'
    """
    poses = _poses(trajectory, key)
    if poses.ndim != 2:
        raise ValueError(f"classify_outcome takes one push, poses [T, 6]; got {tuple(poses.shape)} (use classify_outcomes)")
    return classify_outcomes(poses.unsqueeze(0))[0]
