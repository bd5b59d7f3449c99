"""The push's command space for the active loop: c = [x_0, y_0, z_0, theta].

:class:`PushCommandSpace` is the push's implementation of
:class:`curio.intrinsic.CommandSpace`: the box IAC partitions, a random
sampler, the TorchRL action of a command and the command of a recorded motor
command. It lives with the push environment; the region learner itself knows
no push.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from curio._checks import is_int
from curio.envs._commands import THETA_RANGE_DEG, check_start_positions, command_to_action, start_position_xyz
from curio.envs._polyflaps import Polyflap
from curio.envs._scene import PolyflapSpec

__all__ = ["PushCommandSpace", "MOTOR_KEY", "OUTCOME_KEYS", "TARGET_KEY"]

MOTOR_KEY = ("next", "motor_command")
"""Where a push trajectory records its motor command m = [e_0, theta] (the learner's command key)."""
OUTCOME_KEYS = (("next", "effector_pose"), ("next", "polyflap_pose"))
"""What IAC splits by: the effector and polyflap poses along a push (the learner's outcome keys)."""
TARGET_KEY = ("next", "polyflap_pose")
"""What the world model predicts: the polyflap pose (the learner's prediction target)."""
_BOX_MARGIN = 0.01  # m (and rad) added around the start points so the box is never flat


class PushCommandSpace:
    """The motor-command space IAC partitions: c = [x_0, y_0, z_0, theta].

    The start point of e_0 (m, arm frame) and the direction angle theta (rad):
    the parts of the paper's motor command m = [e_0, theta] that vary between
    pushes (the fingertip's start orientation follows from its position).
    Cuts on x separate front from back, on z heights, on y sides.

    Args:
        start_positions: the positions the learner may choose (default all 18).
        polyflap: the polyflap the start points are around (default: the
            paper's); :meth:`of_env` takes an environment's own.

    Examples:
        >>> import torch
        >>> space = PushCommandSpace()
        >>> c = space.encode(17, 90.0)
        >>> space.decode(c)
        (17, 90.0)
        >>> space.sampler(3, torch.Generator().manual_seed(0)).shape
        torch.Size([3, 4])
    """

    def __init__(self, start_positions: Sequence[int] | None = None,
                 polyflap: PolyflapSpec | Polyflap | None = None) -> None:
        self.start_positions = check_start_positions(start_positions)
        if polyflap is not None and not isinstance(polyflap, (PolyflapSpec, Polyflap)):
            raise ValueError(f"polyflap must be a PolyflapSpec, a Polyflap or None, got {type(polyflap).__name__}")
        self.polyflap = polyflap or PolyflapSpec()
        self.points = torch.from_numpy(np.stack([start_position_xyz(p, polyflap) for p in self.start_positions]))
        lo, hi = (math.radians(v) for v in THETA_RANGE_DEG)
        self.low = torch.cat([self.points.min(0).values - _BOX_MARGIN, torch.tensor([lo - 1e-6])])
        self.high = torch.cat([self.points.max(0).values + _BOX_MARGIN, torch.tensor([hi + 1e-6])])

    @classmethod
    def of_env(cls, env: Any) -> PushCommandSpace:
        """The command space of a push environment: its start positions around its own polyflap.

        Examples:
            >>> from curio.envs import make_push_env, PolyflapSpec
            >>> env = make_push_env(start_positions=[5, 17], polyflap=PolyflapSpec(width=0.13))
            >>> space = PushCommandSpace.of_env(env)
            >>> space.start_positions, space.polyflap.width
            ((5, 17), 0.13)
        """
        from curio.envs._torchrl import push_task_of

        task = push_task_of(env)
        return cls(task.start_positions, task.scene.polyflap)

    @property
    def dim(self) -> int:
        return 4

    def encode(self, position: int, theta_deg: float) -> Tensor:
        """The command vector [4] of (start position, theta in degrees)."""
        if not is_int(position) or position not in self.start_positions:
            raise ValueError(f"position must be one of {list(self.start_positions)} (an int), got {position!r}")
        i = self.start_positions.index(position)
        theta = command_to_action(position, theta_deg, self.start_positions)  # checks theta_deg
        del theta
        return torch.cat([self.points[i], torch.tensor([math.radians(float(theta_deg))], dtype=torch.float64)])

    def start_indices(self, commands: Tensor) -> Tensor:
        """The index in ``start_positions`` of each command's nearest start point, ``[n]`` for commands ``[n, 4]``.

        Raises:
            ValueError: ``commands`` is not a finite real tensor ``[n, 4]``.
        """
        if not isinstance(commands, Tensor) or commands.dtype == torch.bool or commands.is_complex():
            raise ValueError(f"commands must be a real tensor [n, 4], got {type(commands).__name__}"
                             + (f" of dtype {commands.dtype}" if isinstance(commands, Tensor) else ""))
        if commands.ndim != 2 or commands.shape[1] != 4:
            raise ValueError(f"commands must have shape [n, 4] ([x0, y0, z0, theta] each), got {tuple(commands.shape)}")
        c = commands.detach().to("cpu", torch.float64)
        if not torch.isfinite(c).all():
            raise ValueError("commands must be finite (no NaN or inf)")
        return self._nearest(c)

    def _nearest(self, commands: Tensor) -> Tensor:
        """:meth:`start_indices` of commands already checked (finite float64 ``[n, 4]`` on the CPU)."""
        return torch.linalg.vector_norm(self.points[None] - commands[:, None, :3], dim=-1).argmin(1)

    def decode(self, command: Tensor) -> tuple[int, float]:
        """(start position, theta in degrees) of a command vector: the nearest start point."""
        command = torch.as_tensor(command, dtype=torch.float64)
        if command.shape != (4,) or not torch.isfinite(command).all():
            raise ValueError(f"command must be 4 finite numbers [x0, y0, z0, theta], got {command.tolist()}")
        i = int(self._nearest(command[None])[0])
        lo, hi = THETA_RANGE_DEG
        theta = min(hi, max(lo, math.degrees(float(command[3]))))
        return self.start_positions[i], round(theta, 6)

    def from_motor_command(self, motor_command: Tensor) -> Tensor:
        """Command vectors [..., 4] from the environment's motor commands m [..., 7]."""
        m = torch.as_tensor(motor_command, dtype=torch.float64)
        if m.shape[-1] != 7:
            raise ValueError(f"motor_command must have last dim 7 ([e_0, theta]), got {tuple(m.shape)}")
        return torch.cat([m[..., :3], m[..., 6:7]], dim=-1)

    def from_recorded(self, value: Tensor) -> Tensor:
        """The command vectors of what a push records at :data:`MOTOR_KEY` (:meth:`from_motor_command`)."""
        return self.from_motor_command(value)

    def describe(self, command: Tensor) -> dict[str, Any]:
        """``position`` and ``theta_deg`` of a command (the learner's history records them)."""
        position, theta = self.decode(command)
        return {"position": position, "theta_deg": theta}

    def sampler(self, n: int, generator: torch.Generator) -> Tensor:
        """``n`` random commands: a start position uniformly, theta in whole degrees of [60, 120)."""
        idx = torch.randint(len(self.start_positions), (n,), generator=generator)
        lo, hi = THETA_RANGE_DEG
        theta = torch.randint(int(lo), int(hi), (n,), generator=generator).double().deg2rad()
        return torch.cat([self.points[idx], theta[:, None]], dim=-1)

    def action(self, command: Tensor) -> Tensor:
        """The TorchRL action [2] of a command vector (for an env with the same start positions)."""
        return command_to_action(*self.decode(command), start_positions=self.start_positions)
