"""Motor commands of a push: the 18 start positions, theta, and the action encoding.

A motor command is a start position (1-18, the original's numbering) and a
horizontal direction angle ``theta`` in degrees, in [60, 120]. ``theta = 90``
points from the start position at the centre of the standing flap; larger
angles turn the push counter-clockwise seen from above.

Start positions are the centre of the standing flap moved along its normal
(+0.05 m "front", the side facing away from the lying flap, or -0.05 m
"back", above the lying flap), sideways along the fold (+0.06 m "left" (+y for
an unrotated polyflap), 0 "middle", -0.06 m "right") and to a height above the
table (0.017 m "down", the flap's centre "centre", 0.08 m "up"). Those are
the distances for the default polyflap, whose standing flap is 0.1 m wide
and 0.1 m high; for any other polyflap (:class:`curio.envs.Polyflap` of any
outline) the sideways offset scales with the standing piece's half span
along the fold and the "up" height with its top, so the 18 positions sit
around the object's own footprint in the same way:

==========  =========  ======  ======
positions   side       height  order
==========  =========  ======  ======
1-3         front      down    left, middle, right
4-6         front      centre  left, middle, right
7-9         front      up      left, middle, right
10-18       back       as 1-9
==========  =========  ======  ======

The TorchRL action is a 2-vector in [-1, 1] (see :func:`command_to_action`):
``a[0]`` picks one of the environment's allowed start positions (K of them,
sorted) by K equal bins over [-1, 1]; ``a[1] = (theta - 90) / 30``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np
import torch

from curio._checks import is_real
from curio.envs._polyflaps import Polyflap
from curio.envs._scene import PolyflapSpec

__all__ = [
    "ALL_START_POSITIONS",
    "THETA_RANGE_DEG",
    "NORMAL_OFFSET",
    "SIDE_OFFSET",
    "HEIGHTS",
    "check_start_positions",
    "start_position_name",
    "start_position_xyz",
    "push_direction",
    "command_to_action",
    "action_to_command",
]

ALL_START_POSITIONS: tuple[int, ...] = tuple(range(1, 19))
THETA_RANGE_DEG: tuple[float, float] = (60.0, 120.0)  # degrees; 90 points at the flap's centre
NORMAL_OFFSET = 0.05  # m along the standing flap's normal (front +, back -)
SIDE_OFFSET = 0.06  # m along the fold (left +, right -)
HEIGHTS = {"down": 0.017, "up": 0.08}  # m above the table; "centre" is the flap's centre height
_HALF_SPAN, _TOP = 0.05, 0.1  # m: the default standing flap's half width and top, which SIDE_OFFSET and "up" are for

_SIDES = ("left", "middle", "right")
_LEVELS = ("down", "centre", "up")


def check_start_positions(start_positions: Sequence[int] | None) -> tuple[int, ...]:
    """Validate a set of start positions; ``None`` means all 18. Returns it sorted.

    Examples:
        >>> check_start_positions([3, 1, 2])
        (1, 2, 3)
    """
    if start_positions is None:
        return ALL_START_POSITIONS
    if isinstance(start_positions, (str, bytes, numbers.Number)) or not hasattr(start_positions, "__iter__"):
        raise ValueError(f"start_positions must be a sequence of integers in 1..18 (or None), got {start_positions!r}")
    if isinstance(start_positions, (torch.Tensor, np.ndarray)):
        start_positions = start_positions.tolist()
    raw = list(start_positions)
    if not all(_is_position(p) for p in raw):
        raise ValueError(f"start_positions must be integers in 1..18 (not bools, strings or fractions), got {raw!r}")
    values = [int(p) for p in raw]
    if not values:
        raise ValueError("start_positions must be a non-empty set of integers in 1..18, got []")
    if len(set(values)) != len(values):
        raise ValueError(f"start_positions must not repeat a position, got {values!r}")
    return tuple(sorted(values))


def _is_position(p: object) -> bool:
    """An integer in 1..18 (an int or numpy integer, not a bool; an integral float is accepted)."""
    if isinstance(p, (bool, np.bool_)):
        return False
    if isinstance(p, numbers.Integral):
        return int(p) in ALL_START_POSITIONS
    return isinstance(p, numbers.Real) and math.isfinite(p) and float(p).is_integer() and int(p) in ALL_START_POSITIONS


def _check_position(position: object) -> int:
    if not _is_position(position):
        raise ValueError(f"position must be an integer in 1..18 (not a bool or a string), got {position!r}")
    return int(position)  # type: ignore[call-overload]


def _check_theta(theta_deg: object) -> float:
    if isinstance(theta_deg, (torch.Tensor, np.ndarray)) and theta_deg.ndim == 0 and not theta_deg.dtype == torch.bool:
        theta_deg = theta_deg.item()
    if isinstance(theta_deg, (bool, np.bool_)) or not isinstance(theta_deg, numbers.Real):
        raise ValueError(f"theta_deg must be a number of degrees in [60, 120], got {theta_deg!r}")
    value = float(theta_deg)
    lo, hi = THETA_RANGE_DEG
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"theta_deg must lie in [{lo:g}, {hi:g}] degrees, got {theta_deg!r}")
    return value


def start_position_name(position: int) -> str:
    """Human-readable name, e.g. ``start_position_name(16) == 'back-up-left'``."""
    i = _check_position(position) - 1
    side = "front" if i < 9 else "back"
    return f"{side}-{_LEVELS[(i % 9) // 3]}-{_SIDES[i % 3]}"


def _yaw_rotate(v: Sequence[float], yaw_deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    x, y, z = v
    return np.array([c * x - s * y, s * x + c * y, z])


def _polyflap(polyflap: object) -> PolyflapSpec | Polyflap:
    if polyflap is not None and not isinstance(polyflap, (PolyflapSpec, Polyflap)):
        raise ValueError(f"polyflap must be a PolyflapSpec, a Polyflap or None, got {type(polyflap).__name__}")
    return polyflap or PolyflapSpec()


def start_position_xyz(position: int, polyflap: PolyflapSpec | Polyflap | None = None) -> np.ndarray:
    """The fingertip's start point of a position, in the arm's frame (m), around ``polyflap`` (default: the paper's).

    Examples:
        >>> start_position_xyz(5).round(3).tolist()  # front-centre-middle
        [0.149, 0.2, 0.05]
        >>> from curio.envs import Polyflap
        >>> tall = Polyflap(outline=((-0.2, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.2, 0.1)))
        >>> start_position_xyz(7, tall).round(3).tolist()  # front-up-left: 0.12 m to the side, 0.16 m high
        [0.149, 0.32, 0.16]
    """
    i = _check_position(position) - 1
    pf = _polyflap(polyflap)
    centre = np.asarray(pf.position) + _yaw_rotate(pf.standing_centre_local, pf.yaw_deg)
    normal = _yaw_rotate(pf.standing_normal_local, pf.yaw_deg)
    normal[2] = 0.0
    normal /= np.linalg.norm(normal)
    along = _yaw_rotate((0.0, 1.0, 0.0), pf.yaw_deg)
    n_sign = 1.0 if i < 9 else -1.0
    s_sign = (1.0, 0.0, -1.0)[i % 3]
    level = _LEVELS[(i % 9) // 3]
    side = SIDE_OFFSET * (pf.standing_half_span / _HALF_SPAN)
    xyz = centre + n_sign * NORMAL_OFFSET * normal + s_sign * side * along
    height = HEIGHTS["up"] * (pf.standing_top / _TOP) if level == "up" else HEIGHTS["down"]
    xyz[2] = centre[2] if level == "centre" else pf.position[2] + height
    return xyz


def push_direction(position: int, theta_deg: float, polyflap: PolyflapSpec | Polyflap | None = None) -> np.ndarray:
    """Horizontal unit vector of the push: at the standing flap's centre, turned by theta - 90 degrees."""
    theta_deg = _check_theta(theta_deg)
    pf = _polyflap(polyflap)
    start = start_position_xyz(position, pf)
    centre = np.asarray(pf.position) + _yaw_rotate(pf.standing_centre_local, pf.yaw_deg)
    d = centre - start
    d[2] = 0.0
    d /= np.linalg.norm(d)
    return _yaw_rotate(d, theta_deg - 90.0)


def command_to_action(
    position: int, theta_deg: float, start_positions: Sequence[int] | None = None
) -> torch.Tensor:
    """Encode (start position, theta in degrees) as a TorchRL action in [-1, 1]^2.

    The first entry is an index among ``start_positions``, so an environment
    made with other start positions reads it as another position: pass that
    environment's (or use its ``command_action``,
    :meth:`curio.envs.PushWrapper.command_action`).

    Args:
        position: the start position, 1-18; it must be among ``start_positions``.
        theta_deg: the direction angle in degrees, in [60, 120].
        start_positions: the environment's allowed positions (default: all 18).

    Examples:
        >>> command_to_action(1, 90.0)
        tensor([-0.9444,  0.0000])
        >>> action_to_command(command_to_action(17, 75.0))
        (17, 75.0)
    """
    allowed = check_start_positions(start_positions)
    if not _is_position(position) or int(position) not in allowed:  # type: ignore[call-overload]
        raise ValueError(f"position must be one of the allowed start positions {list(allowed)} (an int), got {position!r}")
    position = int(position)  # type: ignore[call-overload]
    theta_deg = _check_theta(theta_deg)
    k = len(allowed)
    a0 = -1.0 + (2 * allowed.index(position) + 1) / k
    return torch.tensor([a0, (theta_deg - 90.0) / 30.0], dtype=torch.float32)


def action_to_command(
    action: torch.Tensor | np.ndarray | Sequence[float], start_positions: Sequence[int] | None = None
) -> tuple[int, float]:
    """Decode a TorchRL action into (start position 1-18, theta in degrees).

    Raises:
        ValueError: if the action is not 2 finite numbers in [-1, 1].
    """
    allowed = check_start_positions(start_positions)
    if isinstance(action, torch.Tensor):
        if action.dtype == torch.bool or action.is_complex():
            raise ValueError(f"action must be a real tensor (2,), got dtype {action.dtype}")
        a = action.detach().cpu().to(torch.float64).numpy()
    elif isinstance(action, np.ndarray):
        if action.dtype.kind not in "fiu":
            raise ValueError(f"action must be a real array (2,), got dtype {action.dtype}")
        a = action.astype(np.float64)
    elif isinstance(action, (list, tuple)) and all(
        is_real(v) for v in action
    ):
        a = np.asarray(action, dtype=np.float64)
    else:
        raise ValueError(f"action must be a tensor, array or sequence of 2 numbers, got {action!r}")
    if a.shape != (2,):
        raise ValueError(f"action must have shape (2,) (start position code, theta code), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    if np.any(np.abs(a) > 1.0 + 1e-6):
        raise ValueError(f"action must lie in [-1, 1] in both entries, got {a.tolist()}")
    k = len(allowed)
    idx = min(k - 1, max(0, int(math.floor((a[0] + 1.0) / 2.0 * k))))
    theta = 90.0 + 30.0 * float(np.clip(a[1], -1.0, 1.0))
    return allowed[idx], round(theta, 6)
