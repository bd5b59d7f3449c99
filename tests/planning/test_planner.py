"""The goal planner: random shooting and CEM over any command space, as a TensorDict module."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from curio.intrinsic import BoxCommandSpace
from curio.planning import GoalPlanner, PlannerOptions, stream_generator

SPACE = BoxCommandSpace([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0])
WEIGHTS = torch.tensor([[1.0, 0.5, 0.0], [0.0, 1.0, -0.5], [0.2, 0.0, 1.0]], dtype=torch.float64)
CALLS: list[int] = []


def outcome(commands):
    """A known nonlinear model of a 3-d command: what the tiny task's world model predicts."""
    CALLS.append(len(commands))
    return torch.tanh(commands @ WEIGHTS.T)


def cost(outcomes, goals):
    return (outcomes - goals.unsqueeze(-2)).pow(2).sum(-1)


def goals_of(commands):
    return torch.tanh(commands @ WEIGHTS.T)


def test_cem_reaches_goals_that_random_shooting_only_approaches():
    truth = torch.tensor([[0.3, -0.6, 0.8], [-0.9, 0.1, 0.0]], dtype=torch.float64)
    goals = goals_of(truth)
    cem = GoalPlanner(outcome, SPACE, cost, PlannerOptions(population=200, iterations=6)).plan(goals)
    rs = GoalPlanner(outcome, SPACE, cost, PlannerOptions(method="random", population=200)).plan(goals)
    assert cem.command.shape == (2, 3) and cem.cost.shape == (2,) and cem.outcome.shape == (2, 3)
    torch.testing.assert_close(cem.command, truth, atol=2e-2, rtol=0)
    assert bool((cem.cost < 1e-4).all()) and bool((cem.cost < rs.cost).all())
    torch.testing.assert_close(cem.cost, cost(cem.outcome[:, None], goals)[:, 0])


def test_random_shooting_takes_the_best_of_the_sampled_candidates():
    goals = goals_of(torch.tensor([[0.1, 0.2, -0.3]], dtype=torch.float64))
    planner = GoalPlanner(outcome, SPACE, cost, PlannerOptions(method="random", population=64, seed=5))
    got = planner.plan(goals)
    cands = SPACE.sampler(64, stream_generator(5, "planner candidates"))
    costs = cost(outcome(cands)[None], goals)[0]
    torch.testing.assert_close(got.command[0], cands[costs.argmin()])
    assert got.cost.item() == pytest.approx(costs.min().item())


def test_each_round_is_one_batched_call_for_all_goals():
    goals = goals_of(torch.rand(5, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 2 - 1)
    CALLS.clear()
    GoalPlanner(outcome, SPACE, cost, PlannerOptions(population=30, iterations=3)).plan(goals)
    assert CALLS == [150, 150, 150]


def test_candidates_stay_in_the_box_and_the_seed_decides_them():
    far = torch.tensor([[5.0, 5.0, 5.0]], dtype=torch.float64)  # beyond every outcome: CEM pushes to the corner
    a = GoalPlanner(outcome, SPACE, cost, PlannerOptions(population=40, iterations=4, seed=1)).plan(far)
    b = GoalPlanner(outcome, SPACE, cost, PlannerOptions(population=40, iterations=4, seed=1)).plan(far)
    c = GoalPlanner(outcome, SPACE, cost, PlannerOptions(population=40, iterations=4, seed=2)).plan(far)
    assert bool(((a.command >= SPACE.low) & (a.command <= SPACE.high)).all())
    assert torch.equal(a.command, b.command) and not torch.equal(a.command, c.command)


def test_planner_is_a_tensordict_module_with_its_keys():
    planner = GoalPlanner(outcome, SPACE, cost, PlannerOptions(population=50, iterations=2),
                          goal_key=("obs", "goal"), command_key="cmd", action_key=("agent", "action"), cost_key=None)
    assert planner.in_keys == [("obs", "goal")] and planner.out_keys == ["cmd", ("agent", "action")]
    td = TensorDict({"obs": {"goal": torch.zeros(2, 4, 3)}}, batch_size=[2, 4])
    out = planner(td)
    assert out["cmd"].shape == (2, 4, 3) and out["agent", "action"].shape == (2, 4, 3)
    assert out["agent", "action"].dtype == torch.float32 and "planned_cost" not in out.keys()
    with pytest.raises(KeyError, match="goal"):
        planner(TensorDict({}, batch_size=[1]))


@pytest.mark.parametrize(
    "kwargs, match",
    [({"method": "mpc"}, "method"), ({"population": 0}, "population"), ({"iterations": 1.5}, "iterations"),
     ({"elite_fraction": 0.0}, "elite_fraction"), ({"min_std": -1}, "min_std"), ({"seed": -3}, "seed")],
)
def test_bad_options_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PlannerOptions(**kwargs)


def test_bad_planner_arguments_are_named():
    with pytest.raises(ValueError, match="low, high"):
        GoalPlanner(outcome, object(), cost)
    with pytest.raises(ValueError, match="options"):
        GoalPlanner(outcome, SPACE, cost, {"population": 3})
    with pytest.raises(ValueError, match="goals must be"):
        GoalPlanner(outcome, SPACE, cost).plan(torch.zeros(0, 3))


def test_stream_generator_rejects_bad_seeds():
    with pytest.raises(ValueError, match="seed"):
        stream_generator(-1, "x")
    with pytest.raises(ValueError, match="use"):
        stream_generator(0, "")
    assert not math.isnan(torch.rand(1, generator=stream_generator(2**40, "big")).item())
