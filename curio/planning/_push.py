"""The push's outcome model: a world model's forecast of the final polyflap pose of many commands at once.

:class:`PushOutcomeModel` turns command vectors of a
:class:`curio.envs.PushCommandSpace` into the inputs an open-loop forecast
needs (the motor command ``m = [e_0, theta]`` and the commanded fingertip
path, a straight line of :data:`curio.envs.PUSH_LENGTH` from ``e_0``: what
the environment records at ``("next", "effector_target")``), with the
polyflap's start pose, and runs one forecast of them all: one batched call of
a single :class:`~curio.world_models.LSTMWorldModel`, of a stack
(``num_models=M``, the members' final poses averaged) or of a
:class:`curio.intrinsic.RegionEnsemble` (each candidate by its region's model,
the regions as one stack).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor

from curio.envs import EPISODE_STEPS, PUSH_LENGTH, PUSH_STEPS, THETA_RANGE_DEG, PushCommandSpace, push_direction
from curio.envs import push as push_task
from curio.envs._scene import SceneSpec
from curio.world_models import LSTMWorldModel, open_loop_forecast

__all__ = ["PushOutcomeModel"]

_TARGET_KEY = ("next", "effector_target")


class PushOutcomeModel:
    """Forecasts the final polyflap pose ``[K, 6]`` of push commands ``[K, 4]`` with a world model.

    Args:
        model: a fitted :class:`~curio.world_models.LSTMWorldModel` (single or
            a stack) or a :class:`curio.intrinsic.RegionEnsemble` of them.
        space: the command space the commands come from.
        start_poses: the fingertip's start pose ``e_0`` of each of ``space``'s
            start positions ``[P, 6]`` (:meth:`for_scene` works them out).
        polyflap_start: the polyflap's pose at the first step of a push ``[6]``.

    Examples:
        >>> import torch
        >>> from curio.envs import PushCommandSpace
        >>> from curio.world_models import LSTMWorldModel
        >>> space = PushCommandSpace([16, 17])
        >>> model = LSTMWorldModel(generator=torch.Generator().manual_seed(0))
        >>> outcome = PushOutcomeModel.for_scene(model, space)
        >>> batch = outcome.inputs(space.sampler(5, torch.Generator().manual_seed(0)))
        >>> batch.batch_size, batch["next", "effector_target"].shape
        (torch.Size([5, 91]), torch.Size([5, 91, 6]))
    """

    def __init__(self, model: Any, space: PushCommandSpace, start_poses: Tensor, polyflap_start: Tensor) -> None:
        if not isinstance(space, PushCommandSpace):
            raise ValueError(f"space must be a PushCommandSpace, got {type(space).__name__}")
        start_poses = torch.as_tensor(start_poses, dtype=torch.float64)
        if start_poses.shape != (len(space.start_positions), 6) or not torch.isfinite(start_poses).all():
            raise ValueError(f"start_poses must be finite [{len(space.start_positions)}, 6] (one e_0 per start position), "
                             f"got {tuple(start_poses.shape)}")
        polyflap_start = torch.as_tensor(polyflap_start, dtype=torch.float64)
        if polyflap_start.shape != (6,) or not torch.isfinite(polyflap_start).all():
            raise ValueError(f"polyflap_start must be a finite pose [6], got {tuple(polyflap_start.shape)}")
        first = next(iter(model.members.values())) if hasattr(model, "members") else model
        if not isinstance(first, LSTMWorldModel):
            raise ValueError(f"model must be an LSTMWorldModel or a RegionEnsemble of them, got {type(model).__name__}")
        self.model, self.space = model, space
        self.start_poses, self.polyflap_start = start_poses, polyflap_start
        self._keys = (first.motor_key, first.effector_key, first.polyflap_key)
        self._route_key = getattr(model, "motor_key", first.motor_key)  # where an ensemble reads the command it routes by
        # the push's direction at theta = 90 degrees from each start position (others turn it about z)
        self._straight = torch.from_numpy(np.stack([push_direction(p, 90.0) for p in space.start_positions]))

    @classmethod
    def for_scene(cls, model: Any, space: PushCommandSpace, scene: SceneSpec | None = None) -> PushOutcomeModel:
        """The outcome model of ``scene`` (default: the original's): ``e_0`` by its arm's IK, the polyflap's start by one step."""
        env = push_task.load(start_positions=space.start_positions, scene=scene)
        planner = env.task.planner
        start_poses = torch.from_numpy(np.stack([planner.start(p)[1] for p in space.start_positions]))
        env.reset()
        first = env.step(np.asarray(space.action(space.sampler(1, torch.Generator().manual_seed(0))[0]))).observation
        return cls(model, space, start_poses, torch.from_numpy(np.asarray(first["polyflap_pose"], dtype=np.float64)))

    def inputs(self, commands: Tensor) -> TensorDict:
        """The trajectories ``[K, 91]`` a forecast of ``commands [K, 4]`` reads (the polyflap held at its start)."""
        idx = self.space.start_indices(commands)
        lo, hi = (math.radians(v) for v in THETA_RANGE_DEG)
        theta = commands[:, 3].to(torch.float64).clamp(lo, hi)
        turn = theta - math.pi / 2
        d = self._straight[idx]
        c, s = turn.cos(), turn.sin()
        direction = torch.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], -1)  # [K, 3]
        e0 = self.start_poses[idx]
        steps = torch.arange(EPISODE_STEPS, dtype=torch.float64).clamp(max=PUSH_STEPS) / PUSH_STEPS
        path = e0[:, None, :3] + PUSH_LENGTH * steps[None, :, None] * direction[:, None, :]
        k, T = len(commands), EPISODE_STEPS
        target = torch.cat([path, e0[:, None, 3:].expand(k, T, 3)], -1).float()
        motor = torch.cat([e0, theta[:, None]], -1).float()[:, None].expand(k, T, 7)
        flap = self.polyflap_start.float().expand(k, T, 6)
        motor_key, effector_key, polyflap_key = self._keys
        return TensorDict({motor_key: motor, self._route_key: motor, effector_key: target, polyflap_key: flap,
                           _TARGET_KEY: target}, batch_size=[k, T])

    def forecast(self, commands: Tensor) -> Tensor:
        """Forecast polyflap trajectories ``[K, 91, 6]`` (a stack's: ``[M, K, 91, 6]``) of ``commands [K, 4]``."""
        batch = self.inputs(commands)
        if hasattr(self.model, "open_loop_forecast"):
            return self.model.open_loop_forecast(batch)
        return open_loop_forecast(self.model, batch)

    def __call__(self, commands: Tensor) -> Tensor:
        """Final polyflap poses ``[K, 6]`` (float64) of ``commands [K, 4]``; a stack's members averaged."""
        final = self.forecast(commands)[..., -1, :].to(torch.float64)
        return final.mean(0) if final.ndim == 3 else final
