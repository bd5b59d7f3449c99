"""The polyflap pushing scenario: a MuJoCo scene, a dm_control task, a TorchRL env.

Examples:
    >>> from curio.envs import make_push_env, command_to_action, HoldCommand, classify_outcome
    >>> env = make_push_env()
    >>> push = env.rollout(91, HoldCommand(command_to_action(17, 90.0)))  # back-up-middle
    >>> classify_outcome(push)
    'flip'

Importing this package sets no environment variable. Offscreen rendering
(:func:`render_push`) on a machine without a display needs ``MUJOCO_GL=egl``
(or ``osmesa``) set before the import, as the scripts, the tests and CI do;
dm_control otherwise picks GLFW, which needs a display.
"""

from __future__ import annotations

from curio.envs._commands import (
    ALL_START_POSITIONS,
    THETA_RANGE_DEG,
    action_to_command,
    check_start_positions,
    command_to_action,
    push_direction,
    start_position_name,
    start_position_xyz,
)
from curio.envs._command_space import MOTOR_KEY, OUTCOME_KEYS, TARGET_KEY, PushCommandSpace
from curio.envs._batch import PushSimulator, rollout_pushes
from curio.envs._dataset import (
    collect_dataset,
    collect_pushes,
    load_dataset,
    load_dataset_metadata,
    sample_commands,
    save_dataset,
)
from curio.envs._outcome import OUTCOMES, classify_outcome, classify_outcomes
from curio.envs._render import render_push, save_frames
from curio.envs._scenario import SCENARIOS, SECTORS, PushPerturbation, Scenario, Sector, check_scenario
from curio.envs._gallery import render_polyflap
from curio.envs._polyflaps import FAMILIES, Polyflap, sample_polyflaps
from curio.envs._scene import ArmSpec, PolyflapSpec, SceneSpec, build_mjcf
from curio.envs._torchrl import (
    EPISODE_STEPS,
    OBSERVATION_KEYS,
    CommandSchedule,
    HoldCommand,
    PushWrapper,
    WholePushEnv,
    actions_for,
    make_push_env,
    push_task_of,
)
from curio.envs.push import CONTROL_TIMESTEP, PUSH_LENGTH, PUSH_STEPS

__all__ = [
    "ALL_START_POSITIONS",
    "THETA_RANGE_DEG",
    "CONTROL_TIMESTEP",
    "PUSH_LENGTH",
    "PUSH_STEPS",
    "EPISODE_STEPS",
    "OBSERVATION_KEYS",
    "PushWrapper",
    "WholePushEnv",
    "OUTCOMES",
    "ArmSpec",
    "SCENARIOS",
    "SECTORS",
    "PushPerturbation",
    "Scenario",
    "Sector",
    "check_scenario",
    "PolyflapSpec",
    "Polyflap",
    "FAMILIES",
    "sample_polyflaps",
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
    "render_polyflap",
    "save_frames",
    "classify_outcome",
    "classify_outcomes",
    "make_push_env",
    "push_task_of",
    "HoldCommand",
    "CommandSchedule",
]
