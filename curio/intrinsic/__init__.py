"""Intrinsic motivation: Intelligent Adaptive Curiosity (IAC) and the active loop.

:class:`IAC` is the interest model of the paper's active-learning loop: it
splits the motor-command box into regions by the variance of the sensory
outcomes, tracks each region's learning progress and picks the next command
epsilon-greedily by learning progress (:mod:`curio.intrinsic._iac`). Its
rivals, with the same region tree, are :class:`RIAC` (R-IAC-style: split
where progress differs most, choice in proportion to progress),
:class:`ErrorMaxInterest` (the region of highest recent error),
:class:`UniformInterest` (uniform choice, with or without the partition) and
:class:`OracleInterest` (told which commands are worth learning: the bound of
allocation) (:mod:`curio.intrinsic._interest`). Each of them is two parts
at once, a region tree and a choice over its regions; a :class:`Chooser` of
any other kind (one that knows no regions) pairs with a :class:`RegionTree`
(:mod:`curio.intrinsic._parts`). Every model has a spec name in one
registry (:func:`register`, :func:`interest_from_spec`,
:mod:`curio.intrinsic._registry`): ``iac(split=errors, floor=0.01)``,
``uniform(partition=iac)``, ``alp_gmm`` (:class:`AlpGmm`, a chooser with no
regions of its own, :mod:`curio.intrinsic._alp_gmm`), ...
:class:`RegionLearner` keeps a world model and a replay buffer per region of
any :class:`CommandSpace` (the push's is :class:`curio.envs.PushCommandSpace`)
and :class:`CuriosityPolicy` drives a TorchRL collector with it
(:mod:`curio.intrinsic._curiosity`); :class:`RegionEnsemble` routes sequences
to their region's model. The region models are
:class:`~curio.world_models.LSTMWorldModel` models or any :class:`WorldModel`. :class:`PredictionErrorReward` and
:class:`LearningProgressReward` are TorchRL transforms that write curiosity
rewards for other experiments (:mod:`curio.intrinsic._reward`).

This package knows no push and loads neither MuJoCo nor dm_control: the
interest models need torch alone. The names that need torchrl
(:class:`RegionLearner`, :class:`CuriosityPolicy`, :class:`RegionEnsemble`,
:class:`LearnerOptions`, :class:`CommandSpace`, the reward transforms) load
their modules on first use (PEP 562): ``torchrl.data`` and ``torchrl.envs``
import MuJoCo themselves whenever it is installed (torchrl 0.15 probes
``importlib.util.find_spec("mujoco.mjx")``, which imports ``mujoco``), and a
user of :class:`IAC` alone should not pay for that.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from curio.intrinsic._interest import RIAC, ErrorMaxInterest, OracleInterest, UniformInterest
from curio.intrinsic._parts import Chooser, RegionTree
from curio.intrinsic._alp_gmm import AlpGmm, AlpGmmOptions
from curio.intrinsic._registry import (
    InterestEntry,
    InterestSpec,
    Option,
    canonical_spec,
    describe_registry,
    interest_entry,
    interest_from_spec,
    parse_spec,
    register,
    register_preset,
    registered_names,
    resolve_spec,
    unregister,
)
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

_LAZY = {
    "BoxCommandSpace": "curio.intrinsic._curiosity",
    "CommandSpace": "curio.intrinsic._curiosity",
    "CuriosityPolicy": "curio.intrinsic._curiosity",
    "LearnerOptions": "curio.intrinsic._curiosity",
    "RegionEnsemble": "curio.intrinsic._curiosity",
    "RegionLearner": "curio.intrinsic._curiosity",
    "WorldModel": "curio.intrinsic._curiosity",
    "LearningProgressReward": "curio.intrinsic._reward",
    "PredictionErrorReward": "curio.intrinsic._reward",
}

if TYPE_CHECKING:
    from curio.intrinsic._curiosity import (BoxCommandSpace, CommandSpace, CuriosityPolicy, LearnerOptions, RegionEnsemble,
                                            RegionLearner, WorldModel)
    from curio.intrinsic._reward import LearningProgressReward, PredictionErrorReward


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'curio.intrinsic' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "LearningProgressReward",
    "PredictionErrorReward",
    "BoxCommandSpace",
    "CommandSpace",
    "CuriosityPolicy",
    "LearnerOptions",
    "RegionEnsemble",
    "RegionLearner",
    "WorldModel",
    "Chooser",
    "RegionTree",
    "AlpGmm",
    "AlpGmmOptions",
    "InterestEntry",
    "InterestSpec",
    "Option",
    "canonical_spec",
    "describe_registry",
    "interest_entry",
    "interest_from_spec",
    "parse_spec",
    "register",
    "register_preset",
    "registered_names",
    "resolve_spec",
    "unregister",
    "EMPTY_REGION_SCORE",
    "IAC",
    "IACOptions",
    "InterestModel",
    "RIAC",
    "ErrorMaxInterest",
    "UniformInterest",
    "OracleInterest",
    "Region",
    "SplitEvent",
    "learning_progress",
    "windows_from_kappa",
]
