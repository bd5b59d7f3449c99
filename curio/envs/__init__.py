"""The polyflap pushing scenario: a MuJoCo scene, a dm_control task, a TorchRL env.

Examples:
    >>> from curio.envs import make_push_env, command_to_action, HoldCommand, classify_outcome
    >>> env = make_push_env()
    >>> push = env.rollout(91, HoldCommand(command_to_action(17, 90.0)))  # back-up-middle
    >>> classify_outcome(push)
    'flip'
"""

from __future__ import annotations

import os

# Headless by default: dm_control otherwise tries GLFW, which needs a display.
os.environ.setdefault("MUJOCO_GL", "egl")

from curio.envs._commands import (  # noqa: E402
    ALL_START_POSITIONS,
    THETA_RANGE_DEG,
    action_to_command,
    check_start_positions,
    command_to_action,
    push_direction,
    start_position_name,
    start_position_xyz,
)
from curio.envs._command_space import MOTOR_KEY, OUTCOME_KEYS, TARGET_KEY, PushCommandSpace  # noqa: E402
from curio.envs._batch import PushSimulator, rollout_pushes  # noqa: E402
from curio.envs._dataset import (  # noqa: E402
    collect_dataset,
    collect_pushes,
    load_dataset,
    load_dataset_metadata,
    sample_commands,
    save_dataset,
)
from curio.envs._outcome import OUTCOMES, classify_outcome, classify_outcomes  # noqa: E402
from curio.envs._render import render_push, save_frames  # noqa: E402
from curio.envs._scenario import SCENARIOS, SECTORS, PushPerturbation, Scenario, Sector, check_scenario  # noqa: E402
from curio.envs._scene import ArmSpec, PolyflapSpec, SceneSpec, build_mjcf  # noqa: E402
from curio.envs._torchrl import (  # noqa: E402
    EPISODE_STEPS,
    OBSERVATION_KEYS,
    CommandSchedule,
    HoldCommand,
    actions_for,
    make_push_env,
    push_task_of,
)
from curio.envs.push import CONTROL_TIMESTEP, PUSH_LENGTH, PUSH_STEPS  # noqa: E402

__all__ = [
    "ALL_START_POSITIONS",
    "THETA_RANGE_DEG",
    "CONTROL_TIMESTEP",
    "PUSH_LENGTH",
    "PUSH_STEPS",
    "EPISODE_STEPS",
    "OBSERVATION_KEYS",
    "OUTCOMES",
    "ArmSpec",
    "SCENARIOS",
    "SECTORS",
    "PushPerturbation",
    "Scenario",
    "Sector",
    "check_scenario",
    "PolyflapSpec",
    "SceneSpec",
    "build_mjcf",
    "action_to_command",
    "actions_for",
    "check_start_positions",
    "command_to_action",
    "push_direction",
    "start_position_name",
    "start_position_xyz",
    "MOTOR_KEY",
    "OUTCOME_KEYS",
    "TARGET_KEY",
    "PushCommandSpace",
    "PushSimulator",
    "rollout_pushes",
    "collect_dataset",
    "collect_pushes",
    "load_dataset",
    "load_dataset_metadata",
    "sample_commands",
    "save_dataset",
    "render_push",
    "save_frames",
    "classify_outcome",
    "classify_outcomes",
    "make_push_env",
    "push_task_of",
    "HoldCommand",
    "CommandSchedule",
]
