"""Goals of a push and their cost: a final polyflap pose, or an affordance with a place.

A goal is a vector ``[x, y, yaw, flip]`` (:data:`GOAL_DIM`), NaN where the
goal does not care, so that pose goals and affordance goals travel in one
tensor (a TensorDict entry, a batch of mixed goals):

- :meth:`PoseGoal.vector`: ``[x, y, yaw, nan]``: end with the fold point at
  ``(x, y)`` (m, arm frame) turned to ``yaw`` (rad, about the vertical);
- :meth:`AffordanceGoal.vector`: ``[x, y, nan, 1]`` (flip it, ending near
  ``(x, y)``) or ``[x, y, nan, 0]`` (slide it to ``(x, y)``); the place may be
  NaN (flip it anywhere; slide it anywhere).

:class:`GoalCost` scores final poses against goals in units of the success
tolerances (2 cm, 15 degrees), so that a cost below one on each term is a
goal reached; :func:`goal_reached` is the success test itself, with the
affordance read by :func:`curio.envs.classify_outcomes`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import torch
from torch import Tensor

from curio._checks import is_real

__all__ = ["GOAL_DIM", "PoseGoal", "AffordanceGoal", "GoalCost", "goal_reached", "tilt", "yaw_error"]

GOAL_DIM = 4
"""Size of a goal vector ``[x, y, yaw, flip]``."""
_FLIP_TILT = math.radians(45.0)  # curio.envs' flip threshold (FLIP_TILT_DEG)
_SLIDE_DISTANCE = 0.01  # m: curio.envs' slide threshold (SLIDE_DISTANCE)


def _real(name: str, v: float, finite: bool = True) -> float:
    if not is_real(v) or (finite and not math.isfinite(float(v))):
        raise ValueError(f"{name} must be a finite real number, got {v!r}")
    return float(v)


@dataclasses.dataclass(frozen=True)
class PoseGoal:
    """End the push with the polyflap's fold point at ``(x, y)`` (m), turned to ``yaw`` (rad).

    Examples:
        >>> PoseGoal(0.25, 0.2, 0.5).vector()
        tensor([0.2500, 0.2000, 0.5000,    nan], dtype=torch.float64)
    """

    x: float
    y: float
    yaw: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "yaw"):
            _real(name, getattr(self, name))

    def vector(self) -> Tensor:
        """The goal vector ``[x, y, yaw, nan]``."""
        return torch.tensor([self.x, self.y, self.yaw, math.nan], dtype=torch.float64)


@dataclasses.dataclass(frozen=True)
class AffordanceGoal:
    """Make the push ``"flip"`` or ``"slide"`` the polyflap, optionally ending at a place ``(x, y)`` (m).

    Examples:
        >>> AffordanceGoal("flip").vector()
        tensor([nan, nan, nan, 1.], dtype=torch.float64)
        >>> AffordanceGoal("slide", place=(0.3, 0.2)).vector()
        tensor([0.3000, 0.2000,    nan, 0.0000], dtype=torch.float64)
    """

    outcome: Literal["slide", "flip"]
    place: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.outcome not in ("slide", "flip"):
            raise ValueError(f"outcome must be 'slide' or 'flip', got {self.outcome!r}")
        if self.place is not None:
            if not isinstance(self.place, (tuple, list)) or len(self.place) != 2:
                raise ValueError(f"place must be None or (x, y) in metres, got {self.place!r}")
            for v in self.place:
                _real("place", v)

    def vector(self) -> Tensor:
        """The goal vector ``[x, y, nan, flip]`` (``x, y`` NaN without a place)."""
        x, y = self.place if self.place is not None else (math.nan, math.nan)
        return torch.tensor([x, y, math.nan, 1.0 if self.outcome == "flip" else 0.0], dtype=torch.float64)


def _up(p: Tensor) -> Tensor:
    """The body's up axis (world frame) of poses ``[..., 6]`` (angles R = Rz Rx Ry)."""
    rx, ry, rz = p[..., 3], p[..., 4], p[..., 5]
    cx, sx, cy, sy, cz, sz = rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin()
    return torch.stack([cz * sy + sz * sx * cy, sz * sy - cz * sx * cy, cx * cy], dim=-1)


def tilt(final: Tensor, start: Tensor) -> Tensor:
    """Angle (rad) between the up axes of poses ``final [..., 6]`` and ``start [..., 6]`` (a flip: above 45 degrees)."""
    return torch.arccos((_up(final) * _up(start)).sum(-1).clamp(-1.0, 1.0))


def yaw_error(yaw: Tensor, goal_yaw: Tensor) -> Tensor:
    """``|yaw - goal_yaw|`` wrapped to ``[0, pi]``."""
    return torch.remainder(yaw - goal_yaw + math.pi, 2 * math.pi).sub(math.pi).abs()


def _check_goals(goals: Tensor) -> Tensor:
    if not isinstance(goals, Tensor) or goals.shape[-1:] != (GOAL_DIM,) or not goals.is_floating_point():
        raise ValueError(f"goals must be a float tensor [..., {GOAL_DIM}] ([x, y, yaw, flip], NaN: any), "
                         f"got {type(goals).__name__}{'' if not isinstance(goals, Tensor) else f' {tuple(goals.shape)}'}")
    flip = goals[..., 3]
    if not bool((flip.isnan() | (flip == 0) | (flip == 1)).all()):
        raise ValueError("goals' flip entry must be 0 (slide), 1 (flip) or NaN (a pose goal)")
    return goals


@dataclasses.dataclass(frozen=True)
class GoalCost:
    """The cost of final polyflap poses for goals, in units of the success tolerances.

    ``cost = d_xy / position_tolerance + yaw_err / yaw_tolerance + affordance``,
    each term only where the goal sets it; the affordance term is zero once
    the tilt is past (flip) or below (slide) the flip threshold by
    ``margin_deg``, and rises by one per ``yaw_tolerance`` of tilt short of it
    (a slide without a place also pays for moving less than the slide distance).

    Args:
        start: the polyflap's pose at the start of a push ``[6]`` (tilt and
            travel are measured from it).
        position_tolerance: metres counted as one unit of cost (success: within it).
        yaw_tolerance_deg: degrees counted as one unit of cost.
        margin_deg: how far past the flip threshold the affordance term asks to be.

    Examples:
        >>> start = torch.tensor([0.2, 0.2, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64)
        >>> cost = GoalCost(start)
        >>> final = torch.tensor([[0.22, 0.2, 0.0, 0.0, 0.0, 0.0], [0.2, 0.2, 0.0, 0.0, -1.57, 0.0]], dtype=torch.float64)
        >>> [round(c, 6) for c in cost(final, PoseGoal(0.2, 0.2, 0.0).vector()).tolist()]
        [1.0, 0.0]
        >>> cost(final, AffordanceGoal("flip").vector())[1].item()
        0.0
    """

    start: Tensor
    position_tolerance: float = 0.02
    yaw_tolerance_deg: float = 15.0
    margin_deg: float = 10.0

    def __post_init__(self) -> None:
        start = torch.as_tensor(self.start, dtype=torch.float64)
        if start.shape != (6,) or not torch.isfinite(start).all():
            raise ValueError(f"start must be a finite pose [6] (x, y, z, rx, ry, rz), got shape {tuple(start.shape)}")
        object.__setattr__(self, "start", start)
        for name in ("position_tolerance", "yaw_tolerance_deg", "margin_deg"):
            v = _real(name, getattr(self, name))
            if v < 0 or (v == 0 and name != "margin_deg"):
                raise ValueError(f"{name} must be > 0 (margin_deg >= 0), got {v!r}")

    def __call__(self, final: Tensor, goals: Tensor) -> Tensor:
        """Costs ``[..., K]`` of final poses ``[..., K, 6]`` for goals ``[..., 4]`` (one per leading index).

        A goal ``[4]`` broadcasts over any batch of poses ``[..., 6]``, giving ``[...]``.
        """
        goals = _check_goals(goals)
        if not isinstance(final, Tensor) or final.shape[-1:] != (6,):
            raise ValueError(f"final must be poses [..., 6], got {type(final).__name__}")
        final = final.to(torch.float64)
        g = goals.to(torch.float64).unsqueeze(-2) if goals.ndim > 1 else goals
        start = self.start.to(final.device)
        zero = final.new_zeros(())
        dist = torch.linalg.vector_norm(final[..., :2] - g[..., :2], dim=-1)
        cost = torch.where(g[..., 0].isnan(), zero, dist / self.position_tolerance)
        yaw = yaw_error(final[..., 5], g[..., 2]) / math.radians(self.yaw_tolerance_deg)
        cost = cost + torch.where(g[..., 2].isnan(), zero, yaw)
        t = tilt(final, start)
        margin, unit = math.radians(self.margin_deg), math.radians(self.yaw_tolerance_deg)
        flip_short = torch.relu(_FLIP_TILT + margin - t) / unit
        slide_short = torch.relu(t - (_FLIP_TILT - margin)) / unit
        moved = torch.linalg.vector_norm(final[..., :2] - start[:2], dim=-1)
        slide_short = slide_short + torch.where(
            g[..., 0].isnan(), torch.relu(_SLIDE_DISTANCE * 1.5 - moved) / self.position_tolerance, zero)
        aff = torch.where(g[..., 3] == 1, flip_short, slide_short)
        return cost + torch.where(g[..., 3].isnan(), zero, aff)


def goal_reached(final: Tensor, goals: Tensor, start: Tensor, *, position_tolerance: float = 0.02,
                 yaw_tolerance_deg: float = 15.0) -> Tensor:
    """Whether each final pose ``[N, 6]`` reaches its goal ``[N, 4]``: bool ``[N]``.

    A pose goal is reached within ``position_tolerance`` (m) and
    ``yaw_tolerance_deg``; an affordance goal when
    :func:`curio.envs.classify_outcomes` of ``(start, final)`` names its
    affordance (and, with a place, within ``position_tolerance`` of it).

    Examples:
        >>> start = torch.zeros(6, dtype=torch.float64)
        >>> final = torch.tensor([[0.01, 0.0, 0.0, 0.0, 0.0, 0.1], [0.0, 0.0, 0.0, 0.0, -1.5, 0.0]], dtype=torch.float64)
        >>> goals = torch.stack([PoseGoal(0.0, 0.0, 0.0).vector(), AffordanceGoal("slide").vector()])
        >>> goal_reached(final, goals, start).tolist()
        [True, False]
    """
    from curio.envs import classify_outcomes

    goals = _check_goals(goals).to(torch.float64)
    final = torch.as_tensor(final, dtype=torch.float64)
    if final.ndim != 2 or final.shape[-1] != 6 or goals.shape != (len(final), GOAL_DIM):
        raise ValueError(f"final must be [N, 6] and goals [N, {GOAL_DIM}], got {tuple(final.shape)} and {tuple(goals.shape)}")
    start = torch.as_tensor(start, dtype=torch.float64).expand(len(final), 6)
    dist = torch.linalg.vector_norm(final[:, :2] - goals[:, :2], dim=-1)
    ok = goals[:, 0].isnan() | (dist <= position_tolerance)
    ok &= goals[:, 2].isnan() | (yaw_error(final[:, 5], goals[:, 2]) <= math.radians(yaw_tolerance_deg))
    labels = classify_outcomes(torch.stack([start, final], 1)) if len(final) else []
    want = ["flip" if f == 1 else "slide" for f in goals[:, 3].tolist()]
    aff = torch.tensor([g != g or lab == w for g, lab, w in zip(goals[:, 3].tolist(), labels, want)], dtype=torch.bool)
    return ok & aff
