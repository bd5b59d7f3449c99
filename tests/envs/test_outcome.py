"""classify_outcome: the labels and their thresholds."""

from __future__ import annotations

import math

import pytest
import torch

from curio.envs import classify_outcome, classify_outcomes
from curio.envs._outcome import FLIP_TILT_DEG, SLIDE_DISTANCE, SLIDE_YAW_DEG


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
    assert classify_outcome(back) == "none"  # 17 degrees of tilt, no travel, no turn


def _moved(dx: float = 0.0, dy: float = 0.0, yaw_deg: float = 0.0, tilt_deg: float = 0.0) -> torch.Tensor:
    """Still poses whose last pose has moved by (dx, dy), turned by yaw_deg and tilted (about y) by tilt_deg."""
    p = _poses()
    p[-1, 0] += dx
    p[-1, 1] += dy
    p[-1, 5] += math.radians(yaw_deg)
    p[-1, 4] += math.radians(tilt_deg)
    return p


@pytest.mark.parametrize(
    "below, above",
    [
        (dict(tilt_deg=FLIP_TILT_DEG - 0.1), dict(tilt_deg=FLIP_TILT_DEG + 0.1)),
        (dict(tilt_deg=-(FLIP_TILT_DEG - 0.1)), dict(tilt_deg=-(FLIP_TILT_DEG + 0.1))),
        (dict(dx=SLIDE_DISTANCE - 1e-4), dict(dx=SLIDE_DISTANCE + 1e-4)),
        (dict(dx=-(SLIDE_DISTANCE - 1e-4)), dict(dx=-(SLIDE_DISTANCE + 1e-4))),
        (dict(dx=0.6 * SLIDE_DISTANCE, dy=0.79 * SLIDE_DISTANCE), dict(dx=0.6 * SLIDE_DISTANCE, dy=0.81 * SLIDE_DISTANCE)),
        (dict(yaw_deg=SLIDE_YAW_DEG - 0.1), dict(yaw_deg=SLIDE_YAW_DEG + 0.1)),
        (dict(yaw_deg=-(SLIDE_YAW_DEG - 0.1)), dict(yaw_deg=-(SLIDE_YAW_DEG + 0.1))),
    ],
)
def test_thresholds_at_their_boundaries(below, above):
    # just below a threshold nothing happened; just above it, its label (a flip also beats any slide)
    label = "flip" if "tilt_deg" in above else "slide"
    assert classify_outcomes(torch.stack([_moved(**below), _moved(**above)])) == ["none", label]


def test_a_tilt_under_the_flip_threshold_with_travel_is_a_slide():
    assert classify_outcome(_moved(dx=0.02, tilt_deg=FLIP_TILT_DEG - 0.1)) == "slide"
    assert classify_outcome(_moved(dx=0.02, yaw_deg=30.0, tilt_deg=FLIP_TILT_DEG + 0.1)) == "flip"


def test_bad_poses_raise():
    with pytest.raises(ValueError, match="shape"):
        classify_outcome(torch.zeros(10, 5))
    with pytest.raises(ValueError, match="finite"):
        p = _poses()
        p[3, 0] = float("nan")
        classify_outcome(p)
    with pytest.raises(ValueError, match="classify_outcomes"):
        classify_outcome(torch.zeros(2, 10, 6))
