"""Goals, their cost and the success test, by value."""

from __future__ import annotations

import math

import pytest
import torch

from curio.planning import AffordanceGoal, GoalCost, PoseGoal, goal_reached, tilt, yaw_error

START = torch.tensor([0.2, 0.2, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64)


def pose(x=0.2, y=0.2, ry=0.0, rz=0.0):
    return torch.tensor([x, y, 0.0, 0.0, ry, rz], dtype=torch.float64)


def test_pose_cost_counts_tolerances():
    cost = GoalCost(START)
    goal = PoseGoal(0.25, 0.2, math.radians(30)).vector()
    finals = torch.stack([pose(0.25, 0.2, rz=math.radians(30)), pose(0.27, 0.2, rz=math.radians(30)),
                          pose(0.25, 0.2, rz=math.radians(60)), pose(0.25, 0.2, rz=math.radians(30) + 2 * math.pi)])
    torch.testing.assert_close(cost(finals, goal), torch.tensor([0.0, 1.0, 2.0, 0.0], dtype=torch.float64))


def test_affordance_cost_is_zero_past_the_threshold_and_grows_short_of_it():
    cost = GoalCost(START)
    flipped, upright, tilted = pose(0.15, ry=-math.pi / 2), pose(0.25), pose(0.2, ry=-math.radians(40))
    flip = AffordanceGoal("flip").vector()
    c = cost(torch.stack([flipped, upright, tilted]), flip)
    assert c[0].item() == 0.0
    assert c[1].item() == pytest.approx(55 / 15) and c[2].item() == pytest.approx(15 / 15)
    slide_to = AffordanceGoal("slide", place=(0.25, 0.2)).vector()
    c = cost(torch.stack([upright, flipped, pose(0.2)]), slide_to)
    assert c[0].item() == pytest.approx(0.0, abs=1e-12)
    assert c[1].item() > 3.0 and c[2].item() == pytest.approx(2.5)
    slide_anywhere = cost(torch.stack([pose(0.2), pose(0.23)]), AffordanceGoal("slide").vector())
    assert slide_anywhere[0].item() == pytest.approx(0.75) and slide_anywhere[1].item() == 0.0


def test_costs_of_a_batch_of_goals_each_score_their_own_candidates():
    cost = GoalCost(START)
    goals = torch.stack([PoseGoal(0.2, 0.2, 0.0).vector(), PoseGoal(0.3, 0.2, 0.0).vector()])
    finals = torch.stack([pose(0.2), pose(0.3)]).expand(2, 2, 6)  # [B, K, 6]
    torch.testing.assert_close(cost(finals, goals), torch.tensor([[0.0, 5.0], [5.0, 0.0]], dtype=torch.float64))


def test_goal_reached_by_tolerance_and_by_affordance():
    finals = torch.stack([pose(0.219, rz=math.radians(14)), pose(0.221), pose(0.2, rz=math.radians(16)),
                          pose(0.1, ry=-math.pi / 2), pose(0.3), pose(0.3)])
    goals = torch.stack([PoseGoal(0.2, 0.2, 0.0).vector(), PoseGoal(0.2, 0.2, 0.0).vector(),
                         PoseGoal(0.2, 0.2, 0.0).vector(), AffordanceGoal("flip").vector(),
                         AffordanceGoal("flip").vector(), AffordanceGoal("slide", place=(0.31, 0.2)).vector()])
    assert goal_reached(finals, goals, START).tolist() == [True, False, False, True, False, True]


def test_angles():
    assert yaw_error(torch.tensor(3.0), torch.tensor(-3.0)).item() == pytest.approx(2 * math.pi - 6)
    assert math.degrees(tilt(pose(ry=-math.pi / 2), START).item()) == pytest.approx(90.0)


def test_bad_goals_are_named():
    with pytest.raises(ValueError, match="outcome"):
        AffordanceGoal("topple")
    with pytest.raises(ValueError, match="place"):
        AffordanceGoal("slide", place=(0.1,))
    with pytest.raises(ValueError, match="yaw"):
        PoseGoal(0.1, 0.2, math.nan)
    with pytest.raises(ValueError, match="goals must be"):
        GoalCost(START)(pose()[None], torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError, match="flip entry"):
        GoalCost(START)(pose()[None], torch.tensor([0.0, 0.0, 0.0, 0.5], dtype=torch.float64))
    with pytest.raises(ValueError, match="start"):
        GoalCost(torch.zeros(5))
    with pytest.raises(ValueError, match="position_tolerance"):
        GoalCost(START, position_tolerance=0.0)
