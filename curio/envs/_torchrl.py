"""The pushing task as a TorchRL environment, and policies that hold a command."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from dm_env import StepType
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import DMControlWrapper, EnvBase, TransformedEnv

from curio._checks import is_int
from curio.envs import push as push_task
from curio.envs._batch import PushSimulator
from curio.envs._commands import command_to_action, check_start_positions
from curio.envs._scenario import Scenario, _check_one_friction, check_scenario
from curio.envs._polyflaps import Polyflap
from curio.envs._scene import PolyflapSpec, SceneSpec

__all__ = ["PushWrapper", "WholePushEnv", "make_push_env", "push_task_of", "HoldCommand", "CommandSchedule", "EPISODE_STEPS", "OBSERVATION_KEYS"]

EPISODE_STEPS = push_task.EPISODE_STEPS
OBSERVATION_KEYS: tuple[str, ...] = ("effector_pose", "polyflap_pose", "joint_angles", "motor_command", "effector_target")


class PushWrapper(DMControlWrapper):
    """``DMControlWrapper`` with a lean step for the pushing task.

    The task already emits float32 observations, actions and rewards, so a
    step turns the dm_control time step into tensors directly (no per-key
    spec encoding, no dtype casts). It also writes ``"is_init"`` (True in the
    observation a reset returns, False after a step), as ``InitTracker``
    would, without a transform's per-step cost. Everything else (specs,
    seeding, reset, pixels) is ``DMControlWrapper``'s.

    The action's first entry picks among the environment's own start
    positions (:attr:`start_positions`), so an action encoded for all 18 means
    another position here when the environment allows fewer:
    :meth:`command_action` encodes for this environment.

    Examples:
        >>> env = make_push_env(start_positions=[1, 2, 3])
        >>> env.start_positions
        (1, 2, 3)
        >>> env.command_action(2, 90.0)
        tensor([0., 0.])
        >>> env.command_action(17, 90.0)
        Traceback (most recent call last):
        ...
        ValueError: position must be one of the allowed start positions [1, 2, 3] (an int), got 17
    """

    _flags: tuple[torch.Tensor, torch.Tensor] | None = None

    @property
    def scene(self) -> SceneSpec:
        """The scene the environment simulates (:class:`curio.envs.SceneSpec`)."""
        return self._env.task.scene

    @property
    def polyflap(self) -> PolyflapSpec | Polyflap:
        """The object it pushes (``scene.polyflap``)."""
        return self.scene.polyflap

    @property
    def start_positions(self) -> tuple[int, ...]:
        """The start positions the action's first entry chooses among."""
        return self._env.task.start_positions

    def command_action(self, position: int, theta_deg: float) -> torch.Tensor:
        """The action ``[2]`` of a push from ``position`` (one of :attr:`start_positions`) at ``theta_deg`` degrees.

        :func:`curio.envs.command_to_action` with this environment's start
        positions: a position it does not allow raises ``ValueError``.
        """
        return command_to_action(position, theta_deg, self.start_positions)

    def _make_specs(self, env) -> None:
        super()._make_specs(env)
        # dm_control's default reward spec is float64; the task's rewards are float32.
        self.reward_spec = self.reward_spec.clone().to(torch.float32)
        self.observation_spec["is_init"] = Categorical(2, shape=(*self.batch_size, 1), dtype=torch.bool, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        out = super()._reset(tensordict, **kwargs)
        out.set("is_init", torch.ones(*self.batch_size, 1, dtype=torch.bool, device=self.device))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key)
        timestep = self._env.step(action.detach().cpu().numpy())
        out = {key: torch.from_numpy(np.asarray(value)) for key, value in timestep.observation.items()}
        last = timestep.step_type == StepType.LAST
        terminated = last and timestep.discount is not None and not np.isclose(timestep.discount, 1.0)
        flags = self._flags
        if flags is None:  # the four flags of a step, made once (a clone costs a fraction of torch.tensor)
            flags = self._flags = (torch.zeros(1, dtype=torch.bool), torch.ones(1, dtype=torch.bool))
        reward = timestep.reward
        out[self.reward_key] = (torch.from_numpy(np.array([reward], dtype=np.float32)) if reward
                                else torch.zeros(1, dtype=torch.float32))
        out["done"] = flags[last].clone()
        out["terminated"] = flags[terminated].clone()
        out["truncated"] = flags[last and not terminated].clone()
        out["is_init"] = flags[0].clone()
        if self.device is not None and self.device.type != "cpu":
            return TensorDict(out, batch_size=self.batch_size).to(self.device)
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)


class WholePushEnv(EnvBase):
    """The pushing task with one step per push: the action in, the push's whole trajectory out.

    A step simulates the push the action encodes in MuJoCo's C code
    (:class:`curio.envs.PushSimulator`, ``mujoco.rollout``: no Python per
    control step) and returns its trajectory at ``"push"``: the TensorDict
    ``[91]`` that ``make_push_env().rollout(91, HoldCommand(action))`` gives
    for it, bit for bit (the same keys, shapes, dtypes and numbers). Each
    episode is one step: a reset (``"is_init"`` True, ``"push"`` zeros), then
    the push, which terminates it. A ``Collector`` (``frames_per_batch=1``)
    and :class:`curio.intrinsic.CuriosityPolicy` drive it as they drive the
    per-step environment; ``batch["next", "push"][0]`` is the push.

    Build it with ``make_push_env(level="push", ...)``. Outside the paper's
    scenario a push's perturbation is drawn at its step from the
    environment's seed, in push order, as the per-step environment draws it.

    Examples:
        >>> from curio.envs import make_push_env, command_to_action, HoldCommand
        >>> env = make_push_env(level="push")
        >>> td = env.rollout(1, HoldCommand(command_to_action(5, 90.0)))
        >>> td["next", "push"].shape, td["next", "push", "next", "polyflap_pose"].shape
        (torch.Size([1, 91]), torch.Size([1, 91, 6]))
        >>> bool(td["next", "terminated"][0])
        True
        >>> env.close()
    """

    def __init__(
        self,
        *,
        start_positions: Sequence[int] | None = None,
        scene: SceneSpec | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
        scenario: Scenario | str | None = None,
    ) -> None:
        super().__init__(device=device, batch_size=())
        self.scenario = check_scenario(scenario)
        self._sim = PushSimulator(start_positions=start_positions, scene=scene, nthread=1, chunk_size=1)
        self._random = np.random.RandomState(seed)
        blank = self._sim.blank_trajectory()
        self._blank = blank.to(self.device)
        push_spec = Composite(
            {key: Unbounded(shape=blank.get(key).shape, dtype=blank.get(key).dtype, device=self.device)
             for key in blank.keys(True, True)}, shape=blank.batch_size, device=self.device)
        self.observation_spec = Composite(
            push=push_spec, is_init=Categorical(2, shape=(1,), dtype=torch.bool, device=self.device), shape=())
        self.action_spec = Bounded(-1.0, 1.0, shape=(2,), dtype=torch.float32, device=self.device)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=self.device)
        flag = Categorical(2, shape=(1,), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=())
        self._true, self._false = torch.ones(1, dtype=torch.bool), torch.zeros(1, dtype=torch.bool)

    @property
    def scene(self) -> SceneSpec:
        """The scene the environment simulates (:class:`curio.envs.SceneSpec`)."""
        return self._sim.scene

    @property
    def polyflap(self) -> PolyflapSpec | Polyflap:
        """The object it pushes (``scene.polyflap``)."""
        return self.scene.polyflap

    @property
    def start_positions(self) -> tuple[int, ...]:
        """The start positions the action's first entry chooses among."""
        return self._sim.start_positions

    def command_action(self, position: int, theta_deg: float) -> torch.Tensor:
        """The action ``[2]`` of a push from ``position`` at ``theta_deg`` degrees (see :meth:`PushWrapper.command_action`)."""
        return command_to_action(position, theta_deg, self.start_positions)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        return TensorDict._new_unsafe(
            {"push": self._blank.clone(), "is_init": self._true.clone(), "done": self._false.clone(),
             "terminated": self._false.clone(), "truncated": self._false.clone()}, batch_size=torch.Size([]), device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key).detach().reshape(1, 2).cpu()
        perturbations = self._sim.perturbations(action, self.scenario, self._random)
        push = self._sim.rollout(action, perturbations=perturbations)[0]
        return TensorDict._new_unsafe(
            {"push": push.to(self.device), "is_init": self._false.clone(), "reward": torch.zeros(1),
             "done": self._true.clone(), "terminated": self._true.clone(), "truncated": self._false.clone()},
            batch_size=torch.Size([]), device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._random = np.random.RandomState(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Stops the simulator's thread (idempotent)."""
        self._sim.close()
        super().close(raise_if_closed=False)


def make_push_env(
    *,
    start_positions: Sequence[int] | None = None,
    scene: SceneSpec | None = None,
    polyflap: PolyflapSpec | Polyflap | dict | None = None,
    device: str | torch.device = "cpu",
    seed: int | None = None,
    scenario: Scenario | str | None = None,
    level: Literal["step", "push"] = "step",
) -> PushWrapper | WholePushEnv:
    """The polyflap pushing task as a TorchRL environment.

    The suite-style task (:mod:`curio.envs.push`) wrapped by
    ``torchrl.envs.DMControlWrapper`` (:class:`PushWrapper`, whose step is
    leaner). It needs no transform: the task emits float32 throughout (no
    ``DoubleToFloat``) and the wrapper writes the ``"is_init"`` flag that
    recurrent and command-holding policies read (no ``InitTracker``). Compose
    your own transforms with ``TransformedEnv(make_push_env(), ...)`` or
    ``make_push_env().append_transform(...)``.

    One episode is one push of :data:`EPISODE_STEPS` (91) steps: the action
    is read at the first step (see :func:`curio.envs.command_to_action` for
    its encoding) and held for the rest; the episode then terminates.

    Args:
        start_positions: the allowed start positions, 1-18 (default all);
            the action's first entry picks among them.
        scene: the whole scene (arm, polyflap, friction, timestep).
        polyflap: the polyflap alone (a :class:`PolyflapSpec`, a
            :class:`~curio.envs.Polyflap` of any outline, or either's fields
            as a dict), replacing ``scene.polyflap``.
        device: the device of the TorchRL tensors.
        seed: seed of the environment, an int in [0, 2**32) (in the paper's
            scenario the task draws nothing; in another, the perturbations
            are drawn from it).
        scenario: a :class:`~curio.envs.Scenario` or a name (``"paper"``,
            ``"distractor"``); None is the paper's scenario, unchanged. See
            :mod:`curio.envs._scenario` for what the distractor scenario does
            to the unlearnable and trivial start positions.
        level: ``"step"`` (one step per control step, 30 Hz: this
            :class:`PushWrapper`) or ``"push"`` (one step per whole push, simulated
            in C: a :class:`WholePushEnv`, whose ``"push"`` is the per-step
            episode, the same numbers).

    Examples:
        >>> from curio.envs import make_push_env, command_to_action, HoldCommand
        >>> env = make_push_env()
        >>> td = env.rollout(100, HoldCommand(command_to_action(5, 90.0)))
        >>> td.batch_size, td["next", "polyflap_pose"].shape
        (torch.Size([91]), torch.Size([91, 6]))
        >>> bool(td["next", "terminated"][-1])
        True
    """
    if scene is not None and not isinstance(scene, SceneSpec):
        raise ValueError(f"scene must be None or a SceneSpec, got {type(scene).__name__}")
    if seed is not None and (not is_int(seed) or not 0 <= seed < 2**32):
        raise ValueError(f"seed must be None or an int in [0, 2**32), got {seed!r}")
    scene = scene or SceneSpec()
    if polyflap is not None:
        if isinstance(polyflap, dict):
            polyflap = (Polyflap if "outline" in polyflap else PolyflapSpec)(**polyflap)
        if not isinstance(polyflap, (PolyflapSpec, Polyflap)):
            raise ValueError(f"polyflap must be a PolyflapSpec, a Polyflap or a dict of its fields, got {type(polyflap).__name__}")
        scene = SceneSpec(polyflap=polyflap, arm=scene.arm, table_friction=scene.table_friction,
                          physics_timestep=scene.physics_timestep)
    if not check_scenario(scenario).is_paper:
        _check_one_friction(scene)  # here, not first at the first push's perturbation (Scenario.perturb's check)
    if level == "push":
        return WholePushEnv(start_positions=start_positions, scene=scene, device=device, seed=seed, scenario=scenario)
    if level != "step":
        raise ValueError(f"level must be 'step' or 'push', got {level!r}")
    dm_env = push_task.load(start_positions=start_positions, scene=scene, random=seed, scenario=scenario)
    env = PushWrapper(dm_env, device=device)
    if seed is not None:
        env.set_seed(seed)
    return env


def push_task_of(env: EnvBase) -> push_task.Push:
    """The :class:`curio.envs.push.Push` task inside a TorchRL push environment."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    dm_env = getattr(base, "_env", None)
    task = getattr(dm_env, "task", None)
    if not isinstance(task, push_task.Push):
        raise ValueError(f"env must be an environment made by make_push_env, got {type(env).__name__}")
    return task


def _check_action(action: torch.Tensor, name: str) -> torch.Tensor:
    action = torch.as_tensor(action, dtype=torch.float32)
    if action.shape[-1:] != (2,):
        raise ValueError(f"{name} must have shape [..., 2] (start position code, theta code), got {tuple(action.shape)}")
    if not torch.isfinite(action).all():
        raise ValueError(f"{name} must be finite, got {action.tolist()}")
    if (action.abs() > 1).any():
        raise ValueError(f"{name} must lie in [-1, 1], got {action.tolist()}")
    return action


class HoldCommand(TensorDictModuleBase):
    """A policy that writes the same action at every step (the env reads the first).

    Args:
        action: the action [2] (:func:`curio.envs.command_to_action`), or
            [*batch, 2] for a batched (e.g. ``ParallelEnv``) environment.
        action_key: where to write it.
    """

    def __init__(self, action: torch.Tensor, action_key: str = "action") -> None:
        super().__init__()
        self.in_keys = []
        self.out_keys = [action_key]
        self.action_key = action_key
        self.register_buffer("action", _check_action(action, "action"))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.action.expand(*tensordict.batch_size, 2) if self.action.ndim == 1 else self.action
        tensordict.set(self.action_key, action.to(tensordict.device).clone())
        return tensordict


class CommandSchedule(TensorDictModuleBase):
    """A policy that plays a list of commands, one per episode.

    At each episode start (``is_init``) it takes the next command of the list
    and holds it until the next start; it works in a ``Collector`` and in a
    batched environment (each sub-environment takes the next command when it
    starts an episode). After the list it repeats its last command.

    Args:
        actions: the actions, [n, 2].
        action_key: where to write the action.
        is_init_key: the episode-start flag (written by the environment, or ``InitTracker``).
    """

    def __init__(self, actions: torch.Tensor, action_key: str = "action", is_init_key: str = "is_init") -> None:
        super().__init__()
        actions = _check_action(actions, "actions")
        if actions.ndim != 2 or not len(actions):
            raise ValueError(f"actions must have shape [n, 2] with n >= 1, got {tuple(actions.shape)}")
        self.in_keys = [is_init_key]
        self.out_keys = [action_key]
        self.action_key, self.is_init_key = action_key, is_init_key
        self.register_buffer("actions", actions)
        self.next_index = 0
        self._current: torch.Tensor | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get(self.is_init_key).reshape(-1)
        n_env = is_init.numel()
        if self._current is None or self._current.shape[0] != n_env:
            self._current = self.actions[:1].expand(n_env, 2).clone()
            is_init = torch.ones_like(is_init)
        for i in torch.nonzero(is_init).reshape(-1).tolist():
            self._current[i] = self.actions[min(self.next_index, len(self.actions) - 1)]
            self.next_index += 1
        tensordict.set(self.action_key, self._current.reshape(*tensordict.batch_size, 2).clone())
        return tensordict


def actions_for(
    positions: Sequence[int], thetas_deg: Sequence[float], start_positions: Sequence[int] | None = None
) -> torch.Tensor:
    """Encode lists of (position, theta) as actions [n, 2].

    Raises:
        ValueError: the lists are empty or of different lengths, or an entry is
            refused by :func:`curio.envs.command_to_action`.
    """
    allowed = check_start_positions(start_positions)
    positions, thetas_deg = list(positions), list(thetas_deg)
    if len(positions) != len(thetas_deg) or not positions:
        raise ValueError(f"positions and thetas_deg must be non-empty and of one length, got {len(positions)} "
                         f"and {len(thetas_deg)}")
    return torch.stack([command_to_action(p, t, allowed) for p, t in zip(positions, thetas_deg)])
