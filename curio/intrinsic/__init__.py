"""Intrinsic motivation: Intelligent Adaptive Curiosity (IAC) and the active loop.

:class:`IAC` is the interest model of the paper's active-learning loop: it
splits the motor-command box into regions by the variance of the sensory
outcomes, tracks each region's learning progress and picks the next command
epsilon-greedily by learning progress (:mod:`curio.intrinsic._iac`). Its
rivals, with the same region tree, are :class:`RIAC` (R-IAC-style: split
where progress differs most, choice in proportion to progress),
:class:`ErrorMaxInterest` (the region of highest recent error) and
:class:`UniformInterest` (uniform choice, with or without the partition)
(:mod:`curio.intrinsic._interest`).
:class:`RegionLearner` keeps a world model and a replay buffer per region and
:class:`CuriosityPolicy` drives a TorchRL collector with it
(:mod:`curio.intrinsic._curiosity`); :class:`RegionEnsemble` routes sequences
to their region's model. :class:`PredictionErrorReward` and
:class:`LearningProgressReward` are TorchRL transforms that write curiosity
rewards for other experiments (:mod:`curio.intrinsic._reward`).
"""

from __future__ import annotations

from curio.intrinsic._curiosity import (
    CuriosityPolicy,
    LearnerOptions,
    PushCommandSpace,
    RegionEnsemble,
    RegionLearner,
)
from curio.intrinsic._reward import LearningProgressReward, PredictionErrorReward
from curio.intrinsic._interest import INTEREST_MODELS, RIAC, ErrorMaxInterest, UniformInterest
from curio.intrinsic._iac import (
    EMPTY_REGION_SCORE,
    IAC,
    IACOptions,
    InterestModel,
    Region,
    SplitEvent,
    learning_progress,
    windows_from_kappa,
)

__all__ = [
    "LearningProgressReward",
    "PredictionErrorReward",
    "CuriosityPolicy",
    "LearnerOptions",
    "PushCommandSpace",
    "RegionEnsemble",
    "RegionLearner",
    "EMPTY_REGION_SCORE",
    "IAC",
    "IACOptions",
    "INTEREST_MODELS",
    "InterestModel",
    "RIAC",
    "ErrorMaxInterest",
    "UniformInterest",
    "Region",
    "SplitEvent",
    "learning_progress",
    "windows_from_kappa",
]
