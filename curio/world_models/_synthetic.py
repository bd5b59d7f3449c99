"""A toy analytic "push" with the layout of ``curio.envs`` datasets (no MuJoCo).

The fingertip moves on a straight 0.2 m line in 90 steps (30 Hz) from one of a
few start points around the standing flap of a polyflap at ``(0.2, 0.2, 0)``
(body frame: fold line along y, lying flap along +x, standing flap in the plane
x = 0). Front starts (x < 0.2, moving towards +x) slide the polyflap after
contact; back starts high up (above the lying flap, moving towards -x) flip it
over the fold (``ry`` going 0 -> -pi/2); back starts low slide it towards -x;
a path that passes beside the flap moves nothing. It exists to develop and test
the world model quickly; it is not a physics model.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

__all__ = ["make_synthetic_pushes", "synthetic_classify_outcomes"]

_P0 = (0.2, 0.2, 0.0)
_RADIUS = 0.015
_HALF_WIDTH = 0.05
# (normal offset along x, sideways offset along y, height)
_STARTS = [
    (-0.05, 0.0, 0.017),
    (-0.05, 0.03, 0.05),
    (-0.05, -0.03, 0.017),
    (-0.05, 0.0, 0.08),
    (0.05, 0.0, 0.08),
    (0.05, 0.03, 0.08),
    (0.05, 0.0, 0.017),
    (-0.05, 0.06, 0.017),
    (0.05, -0.06, 0.05),
]


def make_synthetic_pushes(n: int, T: int = 91, *, seed: int = 0, noise: float = 1e-5) -> TensorDict:
    """Makes ``n`` toy push trajectories, a TensorDict ``[n, T]`` like ``curio.envs.collect_dataset``.

    Args:
        n: number of pushes (>= 1).
        T: steps per push (>= 3): step 0 holds the start pose, steps 1..T-1 push.
        seed: seed of the draws (start point, direction, noise).
        noise: std of the Gaussian noise added to the measured poses (m / rad).

    Returns:
        TensorDict ``[n, T]`` with ``("next", k)`` for k in ``motor_command`` [7],
        ``effector_pose`` [6], ``polyflap_pose`` [6], ``effector_target`` [6], and
        ``("next", "start_position")`` [1] (int64 index of the start point).

    Examples:
        >>> td = make_synthetic_pushes(4, T=11, seed=1)
        >>> td.batch_size, td["next", "motor_command"].shape
        (torch.Size([4, 11]), torch.Size([4, 11, 7]))
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"make_synthetic_pushes: n must be a positive int, got {n!r}")
    if not isinstance(T, int) or T < 3:
        raise ValueError(f"make_synthetic_pushes: T must be an int >= 3, got {T!r}")
    g = torch.Generator().manual_seed(seed)
    dt = torch.float64
    starts = torch.tensor(_STARTS, dtype=dt)
    idx = torch.randint(len(_STARTS), (n,), generator=g)
    theta = torch.deg2rad(torch.randint(60, 120, (n,), generator=g).to(dt))
    off = starts[idx]
    p0 = torch.tensor(_P0, dtype=dt)
    e0_pos = torch.stack([p0[0] + off[:, 0], p0[1] + off[:, 1], off[:, 2]], -1)
    front = off[:, 0] < 0
    sign = torch.where(front, 1.0, -1.0).to(dt)
    direction = torch.stack([sign * torch.sin(theta), -sign * torch.cos(theta), torch.zeros_like(theta)], -1)
    s = torch.zeros(T, dtype=dt)
    s[1:] = torch.linspace(1.0 / (T - 1), 1.0, T - 1, dtype=dt) * 0.2
    e_pos = e0_pos[:, None] + s[None, :, None] * direction[:, None]  # [n, T, 3]
    e_ang = torch.tensor([math.pi, 0.0, 0.0], dtype=dt).expand(n, T, 3)
    target = torch.cat([e_pos, e_ang], -1)
    # contact with the standing flap plane x = p0x (front side at x - r, back side x + r)
    contact_x = p0[0] - sign * _RADIUS
    dist_to_contact = (contact_x - e0_pos[:, 0]) * sign  # along x, > 0
    s_contact = dist_to_contact / (direction[:, 0] * sign)  # path length at contact
    y_contact = e0_pos[:, 1] + s_contact * direction[:, 1]
    hits = (y_contact - p0[1]).abs() < _HALF_WIDTH + _RADIUS
    travel = (s[None, :] - s_contact[:, None]).clamp_min(0.0) * hits[:, None]  # [n, T]
    flip = (~front) & (off[:, 2] > 0.06)
    pose = torch.zeros(n, T, 6, dtype=dt)
    pose[..., :3] = p0
    slide = hits & ~flip
    # slide: the flap moves with the fingertip, turning slightly with the lateral offset
    disp = travel[..., None] * direction[:, None]
    pose[..., :3] += disp * slide[:, None, None]
    lever = (y_contact - p0[1]) / _HALF_WIDTH
    pose[..., 5] += (sign * lever)[:, None] * travel * 2.0 * slide[:, None]
    # flip: rotation about the fold, completed after 6 cm of travel (then it rests)
    ry = -(math.pi / 2) * (travel / 0.06).clamp(max=1.0) ** 2
    pose[..., 4] += ry * (flip & hits)[:, None]
    pose[..., 0] += -0.01 * (travel / 0.06).clamp(max=1.0) * (flip & hits)[:, None]
    e_meas = target.clone()
    e_meas[..., :3] += torch.randn(n, T, 3, generator=g, dtype=dt) * noise
    pose = pose + torch.randn(n, T, 6, generator=g, dtype=dt) * noise
    pose[:, 0] = torch.cat([p0, torch.zeros(3, dtype=dt)])
    motor = torch.cat([target[:, 0], theta[:, None]], -1)[:, None].expand(n, T, 7)
    f = torch.float32
    nxt = TensorDict(
        {
            "motor_command": motor.to(f).contiguous(),
            "effector_pose": e_meas.to(f),
            "polyflap_pose": pose.to(f),
            "effector_target": target.to(f),
            "start_position": idx[:, None, None].expand(n, T, 1).contiguous(),
        },
        batch_size=[n, T],
    )
    return TensorDict({"next": nxt}, batch_size=[n, T])


def synthetic_classify_outcomes(poses: torch.Tensor) -> list[str]:
    """Labels toy trajectories ``[N, T, 6]``: "flip" if a tilt exceeds 45 deg, "slide" if it moved > 1 cm.

    Examples:
        >>> td = make_synthetic_pushes(3, T=11)
        >>> set(synthetic_classify_outcomes(td["next", "polyflap_pose"])) <= {"slide", "flip", "none"}
        True
    """
    if poses.dim() != 3 or poses.shape[-1] != 6:
        raise ValueError(f"synthetic_classify_outcomes: poses must be [N, T, 6], got {tuple(poses.shape)}")
    tilt = (poses[..., 3:5] - poses[:, :1, 3:5]).abs().amax(dim=(1, 2))
    moved = (poses[:, -1, :3] - poses[:, 0, :3]).norm(dim=-1)
    out = []
    for t, m in zip(tilt.tolist(), moved.tolist()):
        out.append("flip" if t > math.pi / 4 else ("slide" if m > 0.01 else "none"))
    return out
