"""The active loop's push defaults: a :class:`~curio.intrinsic.RegionLearner` for a push environment.

:class:`~curio.intrinsic.RegionLearner` knows no push: the command space, the
keys and the episode length are its arguments. :func:`push_region_learner`
fills them in with the push's (:class:`curio.envs.PushCommandSpace`,
:data:`curio.envs.MOTOR_KEY`, :data:`curio.envs.OUTCOME_KEYS`,
:data:`curio.envs.TARGET_KEY`, :data:`curio.envs.EPISODE_STEPS`).
"""

from __future__ import annotations

from typing import Any

import torch
from torchrl.envs import EnvBase

from curio.envs import (
    EPISODE_STEPS,
    MOTOR_KEY,
    OUTCOME_KEYS,
    TARGET_KEY,
    HoldCommand,
    PushCommandSpace,
    push_task_of,
)
from curio.intrinsic import RegionLearner
from curio.world_models import LSTMWorldModel

__all__ = ["push_region_learner"]


def push_region_learner(
    env: EnvBase,
    model: LSTMWorldModel | None = None,
    *,
    seed: int = 0,
    space: PushCommandSpace | None = None,
    **kwargs: Any,
) -> RegionLearner:
    """A :class:`~curio.intrinsic.RegionLearner` over a push environment's start positions.

    Args:
        env: a push environment (:func:`curio.envs.make_push_env`).
        model: the initial machine M_0; None: an untrained
            :class:`~curio.world_models.LSTMWorldModel` (seeded by ``seed``) whose
            normalisation is fitted to one probe push (the first start
            position, theta = 90 degrees).
        seed: the learner's seed (and the untrained model's).
        space: the command space (default: the env's start positions; a given
            one must have the env's start positions).
        **kwargs: the other arguments of :class:`~curio.intrinsic.RegionLearner`
            (``options``, ``train_config``, ``prior``, ``interest``).

    Examples:
        >>> from curio.envs import make_push_env
        >>> env = make_push_env(start_positions=[17])
        >>> learner = push_region_learner(env, seed=0)
        >>> learner.space.start_positions, learner.episode_steps
        ((17,), 91)
    """
    allowed = push_task_of(env).start_positions
    space = space or PushCommandSpace(allowed)
    if not isinstance(space, PushCommandSpace):
        raise ValueError(f"space must be None or a PushCommandSpace, got {type(space).__name__}")
    if tuple(space.start_positions) != tuple(allowed):
        # the action's first entry is an index among the env's positions: another list would push from elsewhere
        raise ValueError(f"space's start positions {list(space.start_positions)} must be the env's {list(allowed)}")
    if model is None:
        model = LSTMWorldModel(generator=torch.Generator().manual_seed(seed))
        probe = env.rollout(EPISODE_STEPS, HoldCommand(space.action(space.encode(space.start_positions[0], 90.0))))
        model.fit_normalization(probe.unsqueeze(0))
    return RegionLearner(model, space, seed=seed, command_key=MOTOR_KEY, outcome_keys=OUTCOME_KEYS,
                         target_key=TARGET_KEY, episode_steps=EPISODE_STEPS, **kwargs)
