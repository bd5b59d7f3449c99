"""Goal-directed pushing with a learned world model.

A goal (:class:`PoseGoal`: a final polyflap position and yaw;
:class:`AffordanceGoal`: flip it, or slide it to a place) is a vector
``[x, y, yaw, flip]`` with NaN where it does not care; :class:`GoalCost`
scores predicted final poses against goals in units of the success
tolerances, and :func:`goal_reached` is the success test (within 2 cm and 15
degrees; the affordance right). :class:`GoalPlanner` is the policy: a
TensorDict module that reads the goal, scores candidate commands of any
command space by random shooting or the cross-entropy method
(:class:`PlannerOptions`), each round in one batched call of an outcome model,
and writes the best command and its action. :class:`PushOutcomeModel` is the
push's outcome model: the final pose a world model (single, stack, or region
ensemble) forecasts for each command.

Examples:
    >>> import torch
    >>> from curio.envs import PushCommandSpace
    >>> from curio.world_models import LSTMWorldModel
    >>> space = PushCommandSpace([16, 17])
    >>> outcome = PushOutcomeModel.for_scene(LSTMWorldModel(generator=torch.Generator().manual_seed(0)), space)
    >>> outcome.model.fit_normalization(outcome.inputs(space.sampler(8, torch.Generator().manual_seed(1))))
    >>> planner = GoalPlanner(outcome, space, GoalCost(outcome.polyflap_start), PlannerOptions(population=50, iterations=2))
    >>> planner.plan(PoseGoal(0.25, 0.2, 0.0).vector()).command.shape
    torch.Size([1, 4])
"""

from __future__ import annotations

from curio.planning._goals import GOAL_DIM, AffordanceGoal, GoalCost, PoseGoal, goal_reached, tilt, yaw_error
from curio.planning._planner import GoalPlanner, PlannerOptions, PlanResult
from curio.planning._push import PushOutcomeModel
from curio.planning._seeds import stream_generator

__all__ = [
    "GOAL_DIM",
    "AffordanceGoal",
    "GoalCost",
    "GoalPlanner",
    "PlanResult",
    "PlannerOptions",
    "PoseGoal",
    "PushOutcomeModel",
    "goal_reached",
    "stream_generator",
    "tilt",
    "yaw_error",
]
