"""classify_outcome: the labels and their thresholds."""

from __future__ import annotations

import math

import pytest
import torch

from curio.envs import classify_outcome, classify_outcomes


def _poses(T: int = 20) -> torch.Tensor:
    p = torch.zeros(T, 6)
    p[:, :2] = torch.tensor([0.2, 0.2])
    return p


def test_still_polyflap_is_none():
    p = _poses()
    p[-1, 0] += 0.005  # 5 mm: under the 1 cm threshold
    p[-1, 5] += math.radians(5)
    assert classify_outcome(p) == "none"


def test_travel_or_turn_is_a_slide():
    moved, turned = _poses(), _poses()
    moved[-1, 1] += 0.02
    turned[-1, 5] += math.radians(15)
    assert classify_outcomes(torch.stack([moved, turned])) == ["slide", "slide"]


def test_tipping_over_the_fold_is_a_flip_whatever_the_yaw():
    p = _poses()
    p[:, 4] = torch.linspace(0, -math.pi / 2, 20)
    p[:, 5] = 1.0  # a yawed polyflap
    assert classify_outcome(p) == "flip"
    back = p.clone()
    back[-1, 4] = -0.3  # tipped and fell back: not a flip
    assert classify_outcome(back) == "slide" or classify_outcome(back) == "none"


def test_bad_poses_raise():
    with pytest.raises(ValueError, match="shape"):
        classify_outcome(torch.zeros(10, 5))
    with pytest.raises(ValueError, match="finite"):
        p = _poses()
        p[3, 0] = float("nan")
        classify_outcome(p)
    with pytest.raises(ValueError, match="classify_outcomes"):
        classify_outcome(torch.zeros(2, 10, 6))
