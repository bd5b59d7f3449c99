"""The polyflap pushing task, suite style (cf. ``dm_control/suite/reacher.py``).

One episode is one push. At the first step the motor command is read from the
action (and held for the rest of the episode: later actions are ignored), the
arm is placed at the command's start pose with the polyflap at rest at p_0,
and held there for one control step; each of the next ``PUSH_STEPS`` steps
moves the commanded fingertip point 1/90 of the way along a straight line of
``PUSH_LENGTH`` metres. The episode terminates after the last push step.

Observations, at 30 Hz (one per control step of 1/30 s):

- ``effector_pose`` (6): the fingertip site's pose (see
  :mod:`curio.envs._kinematics` for the angle convention);
- ``polyflap_pose`` (6): the polyflap's pose, angles unwrapped in time;
- ``joint_angles`` (6): the arm's joint angles J1-J6 (rad);
- ``motor_command`` (7): m = [e_0, theta (rad)] (zeros before the first step);
- ``effector_target`` (6): the commanded fingertip pose of this step (the
  line's point, with e_0's orientation).

Examples:
    >>> env = load()
    >>> ts = env.reset()
    >>> sorted(ts.observation)
    ['effector_pose', 'effector_target', 'joint_angles', 'motor_command', 'polyflap_pose']
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Sequence

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from curio.envs._commands import (
    action_to_command,
    check_start_positions,
    push_direction,
    start_position_xyz,
)
from curio.envs._kinematics import DifferentialIK, euler_from_matrix, unwrap_angles
from curio.envs._scenario import PushPerturbation, Scenario, check_scenario
from curio.envs._scene import ARM_JOINTS, SceneSpec, build_mjcf

__all__ = ["CONTROL_TIMESTEP", "PUSH_LENGTH", "PUSH_DURATION", "PUSH_STEPS", "EPISODE_STEPS", "PushPlan",
           "Physics", "Push", "get_model_and_assets", "load"]

CONTROL_TIMESTEP = 1.0 / 30.0  # s: one observation per control step (30 Hz)
PUSH_LENGTH = 0.2  # m travelled by the fingertip
PUSH_DURATION = 3.0  # s taken by the push
PUSH_STEPS = round(PUSH_DURATION / CONTROL_TIMESTEP)  # 90 control steps of pushing
EPISODE_STEPS = PUSH_STEPS + 1  # plus the step that places the arm at its start pose
SETTLE_TIME = 1.0  # s the polyflap is simulated alone to find its resting state
_HOME_Q = np.array([0.785, 0.3, 1.0, 1.0, 0.0, 0.0])  # rad: fingertip 0.2 m above the table, beyond the polyflap


def get_model_and_assets(scene: SceneSpec | None = None) -> tuple[str, dict]:
    """The scene's MJCF string and its (empty) asset dict."""
    return build_mjcf(scene), {}


@dataclasses.dataclass(frozen=True)
class PushPlan:
    """A push worked out in joint space.

    Attributes:
        position: the start position (1-18).
        theta_deg: the direction angle (degrees).
        start_q: the arm's joint angles at the start pose (rad) [6].
        start_pose: e_0, the fingertip's start pose [6].
        path: the commanded fingertip points, step 0 (start) .. PUSH_STEPS [PUSH_STEPS + 1, 3] (m).
        joint_targets: the position servos' targets for each step [PUSH_STEPS + 1, 6] (rad).
    """

    position: int
    theta_deg: float
    start_q: np.ndarray
    start_pose: np.ndarray
    path: np.ndarray
    joint_targets: np.ndarray

    @property
    def motor_command(self) -> np.ndarray:
        """m = [e_0, theta in radians] (7-D)."""
        return np.concatenate([self.start_pose, [math.radians(self.theta_deg)]])


class Physics(dm_mujoco.Physics):
    """Physics with named helpers for the pushing scene.

    The helpers index MuJoCo's arrays by ids looked up once (dm_control's
    ``named`` views cost microseconds per access, which adds up at 30 Hz).
    """

    _ids: dict | None = None

    def _lookup(self) -> dict:
        if self._ids is None:
            m = self.model
            joints = [m.name2id(j, "joint") for j in ARM_JOINTS]
            free = m.name2id("polyflap_free", "joint")
            self._ids = {
                "site": m.name2id("fingertip_site", "site"),
                "body": m.name2id("polyflap", "body"),
                "arm_qpos": np.array([m.jnt_qposadr[j] for j in joints]),
                "arm_dof": np.array([m.jnt_dofadr[j] for j in joints]),
                "free_qpos": slice(int(m.jnt_qposadr[free]), int(m.jnt_qposadr[free]) + 7),
                "free_dof": slice(int(m.jnt_dofadr[free]), int(m.jnt_dofadr[free]) + 6),
                "tip": m.name2id("fingertip", "geom"),
                "flaps": tuple(g for g in range(m.ngeom) if m.geom_bodyid[g] == m.name2id("polyflap", "body")),
            }
        return self._ids

    def effector_pose(self) -> np.ndarray:
        """Fingertip site pose [6] (angles wrapped to (-pi, pi])."""
        i = self._lookup()["site"]
        d = self.data
        return np.concatenate([d.site_xpos[i], euler_from_matrix(d.site_xmat[i])])

    def polyflap_pose(self) -> np.ndarray:
        """Polyflap body pose [6] (angles wrapped to (-pi, pi])."""
        i = self._lookup()["body"]
        d = self.data
        return np.concatenate([d.xpos[i], euler_from_matrix(d.xmat[i])])

    def joint_angles(self) -> np.ndarray:
        """The arm's joint angles J1..J6 (rad)."""
        return self.data.qpos[self._lookup()["arm_qpos"]].copy()

    def set_arm(self, q: np.ndarray) -> None:
        """Place the arm at joint angles ``q`` at rest, its servos holding it there."""
        ids = self._lookup()
        self.data.qpos[ids["arm_qpos"]] = q
        self.data.qvel[ids["arm_dof"]] = 0.0
        self.data.ctrl[:] = q

    def polyflap_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The polyflap free joint's (qpos [7], qvel [6])."""
        ids = self._lookup()
        return self.data.qpos[ids["free_qpos"]].copy(), self.data.qvel[ids["free_dof"]].copy()

    def set_polyflap_state(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
        """Set the polyflap's free joint."""
        ids = self._lookup()
        self.data.qpos[ids["free_qpos"]] = qpos
        self.data.qvel[ids["free_dof"]] = 0.0 if qvel is None else qvel

    def fingertip_contacts(self) -> int:
        """Number of active contacts between the fingertip and the polyflap."""
        ids = self._lookup()
        tip, flaps = ids["tip"], ids["flaps"]
        n = 0
        for c in self.data.contact[: self.data.ncon]:
            if (c.geom1 == tip and c.geom2 in flaps) or (c.geom2 == tip and c.geom1 in flaps):
                n += 1
        return n


class PushPlanner:
    """Works out pushes in joint space for one scene, caching the results.

    The start pose of each position is solved once (many damped least-squares
    iterations from a pose clear of the polyflap); a push's servo targets come
    from differential IK along the line, a few iterations per step, each
    warm-started from the step before; many pushes are planned together
    (:meth:`plan_many`), each with the same result as alone.
    """

    def __init__(self, model: mujoco.MjModel, scene: SceneSpec) -> None:
        self.scene = scene
        self.ik = DifferentialIK(model)
        self._starts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._plans: collections.OrderedDict[tuple[int, float], PushPlan] = collections.OrderedDict()

    def start(self, position: int) -> tuple[np.ndarray, np.ndarray]:
        """(start joint angles [6], start pose e_0 [6]) of a start position."""
        if position not in self._starts:
            target = start_position_xyz(position, self.scene.polyflap)
            arm = self.scene.arm
            guess = self.ik.planar_guess(target, (arm.base_height, arm.upper_arm, arm.forearm, arm.wrist + arm.finger))
            q5 = self.ik.solve(target, guess, iterations=20)
            pos, mat = self.ik.site_pose(q5)
            if np.linalg.norm(pos - target) > 1e-4:
                raise RuntimeError(f"start position {position} is out of the arm's reach (IK error {np.linalg.norm(pos - target):.4f} m)")
            self._starts[position] = (np.concatenate([q5, [0.0]]), np.concatenate([pos, euler_from_matrix(mat)]))
        return self._starts[position]

    def plan(self, position: int, theta_deg: float) -> PushPlan:
        """The plan of a push (cached; at most 4096 plans are kept)."""
        return self.plan_many([(position, theta_deg)])[0]

    def plan_many(self, commands: Sequence[tuple[int, float]]) -> list[PushPlan]:
        """The plans of many pushes, (position, theta_deg) each; those not cached are worked out together.

        The differential IK of all new pushes advances along their lines step
        by step in one batch (:meth:`DifferentialIK.solve_many`), each push
        exactly as it would be alone: :meth:`plan` is this with one command.
        """
        keys = [(int(p), float(t)) for p, t in commands]
        todo = list(dict.fromkeys(k for k in keys if k not in self._plans))
        if todo:
            starts = [self.start(p) for p, _ in todo]
            start_q = np.stack([s[0] for s in starts])
            start_pose = np.stack([s[1] for s in starts])
            direction = np.stack([push_direction(p, t, self.scene.polyflap) for p, t in todo])
            fractions = np.arange(PUSH_STEPS + 1) / PUSH_STEPS
            paths = start_pose[:, None, :3] + PUSH_LENGTH * fractions[None, :, None] * direction[:, None, :]
            targets = np.zeros((len(todo), PUSH_STEPS + 1, 6))
            targets[:, 0] = start_q
            q = start_q[:, :5]
            for k in range(1, PUSH_STEPS + 1):
                q = self.ik.solve_many(paths[:, k], q, iterations=4)
                targets[:, k, :5] = q
            for i, (p, t) in enumerate(todo):
                self._plans[(p, t)] = PushPlan(p, t, start_q[i], start_pose[i], paths[i], targets[i])
        out = []
        for key in keys:
            self._plans.move_to_end(key)
            out.append(self._plans[key])
        while len(self._plans) > max(4096, len(set(keys))):
            self._plans.popitem(last=False)
        return out


class Push(base.Task):
    """Push the polyflap with one motor command per episode.

    Args:
        start_positions: the allowed start positions (default all 18); the
            action's first entry picks among them.
        random: a seed or ``np.random.RandomState``; in the paper's scenario
            the task draws nothing (every push starts from the same state); in
            another scenario the per-push perturbations are drawn from it.
        scenario: a :class:`~curio.envs.Scenario`, a name (``"paper"``,
            ``"distractor"``) or None (the paper's). Outside the paper's
            scenario, at the first step of every push the task applies
            ``scenario.perturb(position, scene, rest_qpos, self.random)``
            (:attr:`perturbation`) to the physics, and its observation noise
            (if any) to the observed polyflap poses.
    """

    def __init__(
        self, start_positions: Sequence[int] | None = None, random=None, scenario: Scenario | str | None = None
    ) -> None:
        self.scenario = check_scenario(scenario)
        self._perturbation: PushPerturbation | None = None
        self._scene: SceneSpec | None = None
        self.start_positions = check_start_positions(start_positions)
        self._planner: PushPlanner | None = None
        self._rest: tuple[np.ndarray, np.ndarray] | None = None
        self._plan: PushPlan | None = None
        self._command32 = self._targets32 = np.zeros(0, np.float32)
        self._step = 0
        self._prev_effector: np.ndarray | None = None
        self._prev_polyflap: np.ndarray | None = None
        super().__init__(random=random)

    @property
    def perturbation(self) -> PushPerturbation | None:
        """The scenario's perturbation of the current push (None in the paper's scenario or before the first step)."""
        return self._perturbation

    @property
    def plan(self) -> PushPlan | None:
        """The current push's plan (``None`` before the first step)."""
        return self._plan

    @property
    def scene(self) -> SceneSpec:
        """The scene the task is bound to (its polyflap, arm, timestep)."""
        if self._scene is None:
            raise RuntimeError("Push.bind(physics, scene) must be called before use (load() does it)")
        return self._scene

    def bind(self, physics: Physics, scene: SceneSpec) -> None:
        """Prepare the planner and the polyflap's resting state for ``physics``."""
        self._planner = PushPlanner(physics.model.ptr, scene)
        self._scene = scene
        with physics.reset_context():
            physics.set_arm(_HOME_Q)
        n = round(SETTLE_TIME / physics.model.opt.timestep)
        for _ in range(n):
            mujoco.mj_step(physics.model.ptr, physics.data.ptr)
        qpos, _ = physics.polyflap_state()
        self._rest = (qpos, np.zeros(6))

    @property
    def rest_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The polyflap's resting free-joint state (qpos [7], qvel [6]) every push starts from."""
        if self._rest is None:
            raise RuntimeError("Push.bind(physics, scene) must be called before use (load() does it)")
        return self._rest[0].copy(), self._rest[1].copy()

    @property
    def planner(self) -> PushPlanner:
        if self._planner is None:
            raise RuntimeError("Push.bind(physics, scene) must be called before use (load() does it)")
        return self._planner

    def initialize_episode(self, physics: Physics) -> None:
        physics.set_arm(_HOME_Q)
        physics.set_polyflap_state(*self._rest)
        self._plan = None
        self._perturbation = None
        self._step = 0
        self._prev_effector = None
        self._prev_polyflap = None
        super().initialize_episode(physics)

    def action_spec(self, physics: Physics) -> specs.BoundedArray:
        return specs.BoundedArray((2,), np.float32, -1.0, 1.0, name="action")

    def before_step(self, action, physics: Physics) -> None:
        if self._step == 0:
            position, theta = action_to_command(np.asarray(action), self.start_positions)
            self._plan = self.planner.plan(position, theta)
            # The observations the plan fixes, as emitted (float32), made once per push.
            self._command32 = self._plan.motor_command.astype(np.float32)
            self._targets32 = np.concatenate(
                [self._plan.path, np.broadcast_to(self._plan.start_pose[3:], (len(self._plan.path), 3))], -1).astype(np.float32)
            physics.set_arm(self._plan.start_q)
            physics.set_polyflap_state(*self._rest)
            if not self.scenario.is_paper:
                self._perturbation = self.scenario.perturb(position, self._scene, self._rest[0], self.random)
                self._perturbation.apply(physics.model.ptr, physics.data.ptr)
            physics.forward()
        else:
            physics.data.ctrl[:] = self._plan.joint_targets[min(self._step, PUSH_STEPS)]
        self._step += 1

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        eff = physics.effector_pose()
        flap = physics.polyflap_pose()
        eff[3:] = unwrap_angles(eff[3:], self._prev_effector)
        flap[3:] = unwrap_angles(flap[3:], self._prev_polyflap)
        self._prev_effector, self._prev_polyflap = eff[3:], flap[3:]
        obs = collections.OrderedDict()
        obs["effector_pose"] = eff.astype(np.float32)
        obs["polyflap_pose"] = (flap.astype(np.float32) if self._perturbation is None
                                else self._perturbation.observe(self._step - 1, flap))
        obs["joint_angles"] = physics.joint_angles().astype(np.float32)
        if self._plan is None:
            obs["motor_command"] = np.zeros(7, np.float32)
            obs["effector_target"] = obs["effector_pose"].copy()
        else:
            obs["motor_command"] = self._command32.copy()
            obs["effector_target"] = self._targets32[min(self._step - 1, PUSH_STEPS)].copy()
        return obs

    def get_reward(self, physics: Physics) -> np.float32:
        return np.float32(0.0)

    def get_termination(self, physics: Physics) -> float | None:
        if self._step >= EPISODE_STEPS:
            return 0.0
        return None


def load(
    start_positions: Sequence[int] | None = None,
    scene: SceneSpec | None = None,
    random=None,
    environment_kwargs: dict | None = None,
    scenario: Scenario | str | None = None,
) -> control.Environment:
    """Build the pushing environment (a ``dm_control.rl.control.Environment``).

    Args:
        start_positions: allowed start positions (default all 18).
        scene: the scene (polyflap shape and material, arm, timestep).
        random: seed or ``np.random.RandomState`` for the task.
        environment_kwargs: extra arguments of ``control.Environment``.
        scenario: the scenario (see :class:`Push`; default the paper's).
    """
    scene = scene or SceneSpec()
    physics = Physics.from_xml_string(*get_model_and_assets(scene))
    task = Push(start_positions=start_positions, random=random, scenario=scenario)
    task.bind(physics, scene)
    kwargs = dict(environment_kwargs or {})
    kwargs.setdefault("control_timestep", CONTROL_TIMESTEP)
    return control.Environment(physics, task, time_limit=float("inf"), **kwargs)
