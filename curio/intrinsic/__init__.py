"""Intrinsic motivation: Intelligent Adaptive Curiosity (IAC).

:class:`IAC` is the interest model of the paper's active-learning loop: it
splits the motor-command box into regions by the variance of the sensory
outcomes, tracks each region's learning progress and picks the next command
epsilon-greedily by learning progress. See :mod:`curio.intrinsic._iac`.
"""

from __future__ import annotations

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
    "EMPTY_REGION_SCORE",
    "IAC",
    "IACOptions",
    "InterestModel",
    "Region",
    "SplitEvent",
    "learning_progress",
    "windows_from_kappa",
]
