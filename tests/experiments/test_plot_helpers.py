"""The geometry and smoothing helpers behind the figures: values, and refusals that name the argument."""

from __future__ import annotations

import math

import pytest
import torch

from curio.experiments._curiosity_plots import sliding_frequency
from curio.experiments._cv_plots import euler_to_matrix, polyflap_corners


def test_sliding_frequency_is_the_share_of_the_last_window_entries():
    assert sliding_frequency([1, 0, 0, 1, 1], window=3).tolist() == pytest.approx([1.0, 0.5, 1 / 3, 1 / 3, 2 / 3])
    assert sliding_frequency([True, False], window=1).tolist() == [1.0, 0.0]


@pytest.mark.parametrize("window", [0, -1, 2.5, True, "3"])
def test_sliding_frequency_refuses_a_window_that_is_no_positive_int(window):
    with pytest.raises(ValueError, match=rf"sliding_frequency: window must be an int >= 1, got {window!r}"):
        sliding_frequency([1, 0, 1], window=window)


def test_euler_to_matrix_gives_rotations_in_both_conventions():
    angles = torch.tensor([[0.3, -0.2, 1.1], [0.0, 0.0, math.pi / 2]], dtype=torch.float64)
    for convention in ("zxy", "xyz"):
        R = euler_to_matrix(angles, convention)
        assert R.shape == (2, 3, 3)
        assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(2, 3, 3), atol=1e-12)
        assert torch.allclose(torch.linalg.det(R), torch.ones(2, dtype=torch.float64))
    # a turn about z alone is the same in both: x goes to y
    assert torch.allclose(euler_to_matrix(angles[1])[:, 0], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), atol=1e-12)


@pytest.mark.parametrize("angles", [torch.zeros(2), torch.zeros(3, 2), torch.zeros(3, dtype=torch.long), [0.0, 0.0, 0.0]])
def test_euler_to_matrix_refuses_what_is_no_floating_tensor_of_three_angles(angles):
    with pytest.raises(ValueError, match=r"euler_to_matrix: angles must be a floating tensor \[\.\., 3\]"):
        euler_to_matrix(angles)


def test_polyflap_corners_at_rest_are_the_flaps_edges():
    c = polyflap_corners(torch.zeros(6, dtype=torch.float64))
    assert c.shape == (2, 4, 3)
    assert torch.allclose(c[0, 1], torch.tensor([0.1, -0.05, 0.0], dtype=torch.float64))  # the lying flap's far edge
    assert torch.allclose(c[1, 1], torch.tensor([0.0, -0.05, 0.1], dtype=torch.float64), atol=1e-12)  # standing: up


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"lying_length": -0.1}, "lying_length must be a finite number > 0"),
    ({"width": float("nan")}, "width must be a finite number > 0"),
    ({"standing_height": True}, "standing_height must be a finite number > 0"),
    ({"fold_angle_deg": float("nan")}, r"fold_angle_deg must be a number in \(0, 180\)"),
    ({"fold_angle_deg": 180}, r"fold_angle_deg must be a number in \(0, 180\)"),
])
def test_polyflap_corners_refuses_a_polyflap_that_cannot_be(kwargs, match):
    with pytest.raises(ValueError, match=f"polyflap_corners: {match}"):
        polyflap_corners(torch.zeros(6), **kwargs)


def test_polyflap_corners_refuses_a_pose_that_is_not_six_numbers():
    with pytest.raises(ValueError, match=r"polyflap_corners: pose must be a floating tensor \[\.\., 6\]"):
        polyflap_corners(torch.zeros(3))
