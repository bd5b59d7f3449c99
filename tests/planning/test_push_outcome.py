"""The push's outcome model: the inputs it forecasts from are what the simulator records; stacks and ensembles."""

from __future__ import annotations

import pytest
import torch

from curio.envs import PushCommandSpace, make_push_env, rollout_pushes
from curio.intrinsic import RegionEnsemble
from curio.planning import GoalCost, GoalPlanner, PlannerOptions, PoseGoal, PushOutcomeModel
from curio.world_models import LSTMWorldModel, open_loop_forecast

SPACE = PushCommandSpace([5, 16, 17])


@pytest.fixture(scope="module")
def pushes():
    """Three simulated pushes and their commands (whole-degree thetas, as the sampler draws)."""
    commands = SPACE.sampler(3, torch.Generator().manual_seed(4))
    commands[0, 3] = torch.tensor(77.5).deg2rad()  # and one between whole degrees
    actions = torch.stack([SPACE.action(c) for c in commands])
    return commands, rollout_pushes(actions, start_positions=SPACE.start_positions)


@pytest.fixture(scope="module")
def outcome_of():
    def make(model):
        return PushOutcomeModel.for_scene(model, SPACE)
    return make


def fitted(seed, data, num_models=None):
    model = LSTMWorldModel(generator=torch.Generator().manual_seed(seed), num_models=num_models, init_range=0.3)
    model.fit_normalization(data if num_models is None else data.expand(num_models, *data.batch_size))
    return model


def test_inputs_are_what_the_simulator_records(pushes, outcome_of):
    commands, data = pushes
    batch = outcome_of(fitted(0, data)).inputs(commands)
    for key in (("next", "motor_command"), ("next", "effector_target")):
        torch.testing.assert_close(batch[key], data[key], atol=1e-6, rtol=0)
    torch.testing.assert_close(batch["next", "polyflap_pose"][:, 0], data["next", "polyflap_pose"][:, 0])


def test_final_poses_are_the_open_loop_forecasts_of_the_recorded_pushes(pushes, outcome_of):
    commands, data = pushes
    model = fitted(0, data)
    got = outcome_of(model)(commands)
    want = open_loop_forecast(model, data)[:, -1].double()
    assert got.shape == (3, 6) and got.dtype == torch.float64
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_a_stack_averages_its_members(pushes, outcome_of):
    commands, data = pushes
    stack = fitted(1, data, num_models=2)
    got = outcome_of(stack)(commands)
    members = torch.stack([open_loop_forecast(stack.member(k), data)[:, -1] for k in range(2)]).double()
    torch.testing.assert_close(got, members.mean(0), atol=1e-5, rtol=1e-5)


def test_an_ensemble_forecasts_each_command_by_its_region(pushes, outcome_of):
    commands, data = pushes
    models = {0: fitted(2, data), 1: fitted(3, data)}
    ensemble = RegionEnsemble(models, lambda m: (m[:, 6] > 1.5).long())  # theta above 86 degrees: region 1
    got = outcome_of(ensemble)(commands)
    for i, theta in enumerate(commands[:, 3].tolist()):
        want = open_loop_forecast(models[int(theta > 1.5)], data[i: i + 1])[0, -1].double()
        torch.testing.assert_close(got[i], want, atol=1e-5, rtol=1e-5)


def test_the_planner_drives_the_push_env_through_a_collector(pushes, outcome_of):
    from torchrl.collectors import Collector
    from torchrl.data import Unbounded
    from torchrl.envs import TensorDictPrimer, TransformedEnv

    commands, data = pushes
    outcome = outcome_of(fitted(0, data))
    planner = GoalPlanner(outcome, SPACE, GoalCost(outcome.polyflap_start),
                          PlannerOptions(population=8, iterations=1, method="random"))
    goal = PoseGoal(0.3, 0.25, 0.4).vector().float()
    env = TransformedEnv(make_push_env(start_positions=SPACE.start_positions),
                         TensorDictPrimer(goal=Unbounded(shape=(4,)), default_value=lambda **_: goal.clone()))
    collector = Collector(env, planner, frames_per_batch=91, total_frames=91)
    batch = next(iter(collector))
    collector.shutdown()
    torch.testing.assert_close(batch["goal"], goal.expand(91, 4), equal_nan=True)
    first = batch[0]  # the push is made with the command planned at its first step
    pushed = SPACE.from_motor_command(first["next", "motor_command"])
    assert SPACE.decode(first["command"].double()) == SPACE.decode(pushed)
    torch.testing.assert_close(first["action"], SPACE.action(first["command"].double()))
    assert first["planned_cost"].item() > 0 and batch["next", "polyflap_pose"].shape == (91, 6)
