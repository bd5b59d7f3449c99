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
from curio.seeds import stream_seed
from curio.intrinsic import RegionLearner
from curio.world_models import LSTMWorldModel

__all__ = ["NORMALISATION_PUSHES", "push_region_learner"]

NORMALISATION_PUSHES: int = 32
"""Pushes the untrained model of :func:`push_region_learner` fits its normalisation on."""


def push_region_learner(
    env: EnvBase,
    model: Any = None,
    *,
    seed: int = 0,
    space: PushCommandSpace | None = None,
    **kwargs: Any,
) -> RegionLearner:
    """A :class:`~curio.intrinsic.RegionLearner` over a push environment's start positions.

    Args:
        env: a push environment (:func:`curio.envs.make_push_env`).
        model: the initial machine M_0 (an :class:`~curio.world_models.LSTMWorldModel`
            or any :class:`~curio.intrinsic.WorldModel`); None: an untrained
            :class:`~curio.world_models.LSTMWorldModel` (seeded by ``seed``) whose
            normalisation is fitted to :data:`NORMALISATION_PUSHES` pushes of
            commands drawn from ``space`` (their stream derived from ``seed``),
            so that its errors start on the scale of the pushes' own spread.
        seed: the learner's seed (and the untrained model's).
        space: the command space (default: :meth:`PushCommandSpace.of_env`,
            the env's start positions around the env's own polyflap; a given
            one must have both).
        **kwargs: the other arguments of :class:`~curio.intrinsic.RegionLearner`
            (``options``, ``train_config``, ``prior``, ``interest``).

    Examples:
        >>> from curio.envs import make_push_env
        >>> env = make_push_env(start_positions=[17])
        >>> learner = push_region_learner(env, seed=0)
        >>> learner.space.start_positions, learner.episode_steps
        ((17,), 91)
    """
    task = push_task_of(env)
    allowed = task.start_positions
    space = space or PushCommandSpace.of_env(env)
    if not isinstance(space, PushCommandSpace):
        raise ValueError(f"space must be None or a PushCommandSpace, got {type(space).__name__}")
    if tuple(space.start_positions) != tuple(allowed):
        # the action's first entry is an index among the env's positions: another list would push from elsewhere
        raise ValueError(f"space's start positions {list(space.start_positions)} must be the env's {list(allowed)}")
    if space.polyflap != task.scene.polyflap:
        # its start points would be around another object: the env would push from elsewhere
        raise ValueError("space must be built for the env's polyflap (PushCommandSpace.of_env(env)), "
                         f"got one for {space.polyflap!r}")
    if model is None:
        model = LSTMWorldModel(generator=torch.Generator().manual_seed(seed))
        draws = torch.Generator().manual_seed(stream_seed(seed, "normalisation"))
        model.fit_normalization(torch.stack([env.rollout(EPISODE_STEPS, HoldCommand(space.action(c)))
                                             for c in space.sampler(NORMALISATION_PUSHES, draws)]))
    return RegionLearner(model, space, seed=seed, command_key=MOTOR_KEY, outcome_keys=OUTCOME_KEYS,
                         target_key=TARGET_KEY, episode_steps=EPISODE_STEPS, **kwargs)
