"""Whole pushes in MuJoCo's C threads: the batch path of the pushing task.

A push's servo targets are planned before it starts
(:attr:`curio.envs.push.PushPlan.joint_targets`), so its physics is open loop:
:class:`PushSimulator` hands many pushes at once to ``mujoco.rollout``
(``nthread`` persistent threads, each running one ``mujoco.rollout.Rollout``
call of a few pushes after another, the GIL released), each from
the full physics state the environment's first step sets up (the arm at the
command's start pose, the polyflap at rest) with each step's targets held for
the control step's physics substeps, and reads the poses at 30 Hz from what
it returns: the states, and the readings of frame sensors added to the
rollout's copy of the scene (the fingertip site's and the polyflap's position
and rotation-matrix columns, copies of ``site_xpos``/``site_xmat`` and
``xpos``/``xmat``), so that no Python runs per control step. The result is the TensorDict [N, 91] that
``make_push_env().rollout(91, HoldCommand(action))`` gives push by push: the
same keys, dtypes and shapes and the same numbers, bit for bit (the same
plans, the same ``mj_step`` sequence, the same kinematics and the same angle
convention and unwrapping; ``tests/envs/test_batch.py`` checks it).

Planning the next chunk of pushes and reading the poses of the last one run
in Python while the rollout of the current chunk runs in C without the GIL.

The TorchRL environment stays the per-step interface (and the one the active
loop's collector drives); this path is for pushes whose commands are known in
advance: datasets, held-out sets, random baselines.

A scenario other than the paper's (:class:`curio.envs.Scenario`) perturbs
pushes: :meth:`PushSimulator.perturbations` draws each push's
:class:`~curio.envs.PushPerturbation` in push order from a
``np.random.RandomState(seed)``, as ``make_push_env(seed=seed,
scenario=...)`` draws them at the first step of each push, and the rollout
starts each push from its perturbed polyflap state in a model copy with its
friction (``mujoco.rollout`` takes one model per push). The same seed and
commands then give the environment's pushes, bit for bit.
"""

from __future__ import annotations

import concurrent.futures
import copy
import functools
import math
import time
from collections.abc import Sequence

import mujoco
import mujoco.rollout
import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from curio.envs import push as push_task
from curio.envs._commands import action_to_command, check_start_positions
from curio.envs._kinematics import unwrap_angles
from curio.envs._scenario import PushPerturbation, Scenario, check_scenario
from curio.envs._scene import SceneSpec

__all__ = ["PushSimulator", "rollout_pushes", "clear_simulators"]

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS
# New pushes planned together: the planner's batched IK costs numpy calls per step whatever the
# number of rows, so planning several chunks at once (ahead of their rollouts) costs less per push.
_PLAN_AHEAD = 64
_OBS_KEYS = ("effector_pose", "polyflap_pose", "joint_angles", "motor_command", "effector_target")


# The batch path's rollout model is the scene's with these sensors added: they copy the fingertip
# site's and the polyflap body's position and rotation-matrix columns (``site_xpos``/``site_xmat``,
# ``xpos``/``xmat``: objtype "xbody" is the body frame, "body" would be its inertial frame) into
# ``sensordata``, so that ``mujoco.rollout`` returns the poses with the states. Position sensors
# only read the kinematics ``mj_forward`` computes anyway: the physics is the same, bit for bit
# (``tests/envs/test_batch.py`` checks the states with and without them).
_POSE_SENSORS = (("site", "fingertip_site"), ("xbody", "polyflap"))
_POSE_WIDTH = 12  # per frame: position (3), then the rotation matrix's x, y and z columns (3 each)


def _with_pose_sensors(xml: str) -> str:
    """The scene's MJCF with the pose sensors of :data:`_POSE_SENSORS` appended (the scene has none of its own)."""
    if "<sensor" in xml or xml.count("</mujoco>") != 1:
        raise ValueError("the scene's MJCF must have no <sensor> section and one </mujoco> (curio.envs._scene.build_mjcf's)")
    lines = []
    for objtype, name in _POSE_SENSORS:
        for kind in ("framepos", "framexaxis", "frameyaxis", "framezaxis"):
            lines.append(f'    <{kind} name="curio_{name}_{kind}" objtype="{objtype}" objname="{name}"/>')
    return xml.replace("</mujoco>", "  <sensor>\n" + "\n".join(lines) + "\n  </sensor>\n</mujoco>")


def _frame_rows(block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions [..., 3] and flat rotation matrices [..., 9] (MuJoCo's row-major ``xmat``) of pose blocks [..., 12]."""
    cols = block[..., 3:12].reshape(*block.shape[:-1], 3, 3)  # [..., column, row]
    return block[..., :3], np.swapaxes(cols, -1, -2).reshape(*block.shape[:-1], 9)


def _euler_rows(mats: np.ndarray) -> np.ndarray:
    """:func:`curio.envs._kinematics.euler_from_matrix` of each row of ``mats`` [M, 9], the same float operations."""
    # math's asin/atan2 (the C library's, as the task's), not numpy's (SIMD kernels that may round otherwise);
    # the clip and the negation are exact in numpy.
    out = np.empty((len(mats), 3))
    out[:, 0] = list(map(math.asin, np.clip(mats[:, 7], -1.0, 1.0).tolist()))
    out[:, 1] = list(map(math.atan2, (-mats[:, 6]).tolist(), mats[:, 8].tolist()))
    out[:, 2] = list(map(math.atan2, (-mats[:, 1]).tolist(), mats[:, 4].tolist()))
    return out


class _Diverged(RuntimeError):
    """MuJoCo warned during some pushes of a rollout (``pushes``: their indices in it)."""

    def __init__(self, pushes: list[int], offset: int = 0) -> None:
        self.pushes = [offset + i for i in pushes]
        super().__init__(f"MuJoCo raised a warning during pushes {self.pushes} of this batch; their physics "
                         "diverged (the TorchRL environment would raise PhysicsError)")


def _check_actions(actions) -> torch.Tensor:
    if not isinstance(actions, (torch.Tensor, np.ndarray, list, tuple)):
        raise TypeError(f"actions must be a tensor [N, 2] (curio.envs.actions_for), got {type(actions).__name__}")
    a = torch.as_tensor(actions)
    if a.dtype.is_complex or a.dtype == torch.bool:
        raise TypeError(f"actions must be real numbers, got dtype {a.dtype}")
    a = a.to(torch.float32)
    if a.ndim != 2 or a.shape[-1] != 2 or a.shape[0] == 0:
        raise ValueError(f"actions must have shape [N, 2] with N >= 1 (start position code, theta code), got {tuple(a.shape)}")
    if not torch.isfinite(a).all():
        raise ValueError("actions must be finite (found NaN or inf)")
    if (a.abs() > 1).any():
        raise ValueError(f"actions must lie in [-1, 1], got values up to {float(a.abs().max())}")
    return a


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


class PushSimulator:
    """Simulates many pushes at once with ``mujoco.rollout`` on persistent threads.

    Args:
        start_positions: the allowed start positions, as in :func:`curio.envs.make_push_env`
            (the action's first entry picks among them; default all 18).
        scene: the scene (default: the original's).
        nthread: rollout threads (1: the rollout runs on one thread beside
            the Python one that plans and reads).
        chunk_size: pushes simulated at once: each thread runs rollout calls
            of ``ceil(chunk_size / nthread)`` pushes one after another
            (memory: about ``(chunk_size + chunk_size / nthread) * 91 * substeps
            * (26 + 24) * 8`` bytes, the states and the pose sensors' readings of
            every substep, e.g. 17 MB for 16 pushes on 2 threads at 1/600 s).

    Examples:
        >>> from curio.envs import PushSimulator, actions_for, classify_outcomes
        >>> with PushSimulator() as sim:
        ...     pushes = sim.rollout(actions_for([17, 5], [90.0, 90.0]))
        >>> pushes.batch_size, classify_outcomes(pushes)
        (torch.Size([2, 91]), ['flip', 'slide'])
    """

    def __init__(
        self,
        *,
        start_positions: Sequence[int] | None = None,
        scene: SceneSpec | None = None,
        nthread: int = 1,
        chunk_size: int = 16,
    ) -> None:
        if scene is not None and not isinstance(scene, SceneSpec):
            raise TypeError(f"scene must be a SceneSpec, got {type(scene).__name__}")
        self.nthread = _positive_int(nthread, "nthread")
        self.chunk_size = _positive_int(chunk_size, "chunk_size")
        self.scene = scene or SceneSpec()
        self.start_positions = check_start_positions(start_positions)
        env = push_task.load(start_positions=self.start_positions, scene=self.scene)
        self._env, self._task, self._physics = env, env.task, env.physics
        self._model = self._physics.model.ptr
        m = self._model
        self.substeps = round(push_task.CONTROL_TIMESTEP / m.opt.timestep)
        self._nstate = mujoco.mj_stateSize(m, _FULL)
        self._qpos_at = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME)  # a full state is time, qpos, ...
        # The batch path's model: the scene's with the pose sensors (the same physics, the poses recorded).
        self._sensed = mujoco.MjModel.from_xml_string(_with_pose_sensors(push_task.get_model_and_assets(self.scene)[0]))
        if (mujoco.mj_stateSize(self._sensed, _FULL), self._sensed.nsensordata) != (self._nstate, 2 * _POSE_WIDTH):
            raise RuntimeError("the scene with pose sensors compiled to another state size")
        self._pool: mujoco.rollout.Rollout | None = None  # simulate()'s pool of nthread threads, made on first use
        self._datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        # The batch path's streams: one rollout on each of nthread threads at a time (see rollout()).
        self._streams = [(mujoco.rollout.Rollout(nthread=0), [mujoco.MjData(self._sensed)]) for _ in range(self.nthread)]
        self._scratch = mujoco.MjData(m)
        self._executor = concurrent.futures.ThreadPoolExecutor(self.nthread, thread_name_prefix="curio-rollout")
        ids = self._physics._lookup()
        self._site, self._body, self._arm_qpos = ids["site"], ids["body"], ids["arm_qpos"]
        self._rest = self._task.rest_state
        # The observation a reset returns (the same for every push) and the state it leaves.
        obs = self._env.reset().observation
        self._reset_obs = {k: np.array(obs[k]) for k in _OBS_KEYS}
        # Unwrapping starts from the reset observation's float64 angles: recompute them as the task did.
        d = self._physics.data
        eff = np.concatenate([d.site_xpos[self._site], _euler_rows(d.site_xmat[self._site][None])[0]])
        flap = np.concatenate([d.xpos[self._body], _euler_rows(d.xmat[self._body][None])[0]])
        self._reset_angles = (eff[3:], flap[3:])
        self._closed = False
        self.cpu_seconds: dict[str, float] = dict.fromkeys(("plan", "setup", "rollout", "read", "assemble", "pushes"), 0.0)
        """CPU seconds :meth:`rollout` has spent since construction, by phase (a benchmark's profile, robust to
        other processes' load): ``plan`` (the planner), ``setup`` (initial states, controls), ``rollout`` (the
        rollout threads' own CPU time), ``read`` (the poses), ``assemble`` (the TensorDict); ``pushes``: how many."""

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Stop the rollout's thread pool (idempotent)."""
        if not self._closed:
            self._closed = True
            self._executor.shutdown(wait=True)
            for pool, _ in self._streams:
                pool.close()
            if self._pool is not None:
                self._pool.close()

    def __enter__(self) -> PushSimulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ stages
    def plans(self, actions: torch.Tensor) -> list[push_task.PushPlan]:
        """The pushes' plans, decoded from the actions as the environment's first step does."""
        commands = [action_to_command(a, self.start_positions) for a in actions.numpy()]
        return self._task.planner.plan_many(commands)

    def initial_states(
        self, plans: Sequence[push_task.PushPlan], perturbations: Sequence[PushPerturbation] | None = None
    ) -> np.ndarray:
        """The full physics state the environment's first step sets up for each plan [n, nstate].

        With ``perturbations`` (one per plan) the polyflap starts from each one's state.
        """
        physics, m = self._physics, self._model
        out = np.empty((len(plans), self._nstate))
        for i, plan in enumerate(plans):
            physics.set_arm(plan.start_q)
            physics.set_polyflap_state(*self._rest)
            if perturbations is not None:
                physics.set_polyflap_state(perturbations[i].polyflap_qpos, np.zeros(6))
            mujoco.mj_getState(m, physics.data.ptr, out[i], _FULL)
        return out

    def perturbations(
        self, actions, scenario: Scenario | str | None, seed: int | np.random.RandomState
    ) -> list[PushPerturbation] | None:
        """Each push's perturbation by ``scenario``, drawn in push order (None in the paper's scenario).

        Args:
            actions: the pushes' actions [N, 2].
            scenario: a :class:`~curio.envs.Scenario` or its name.
            seed: the seed of ``make_push_env(seed=...)`` whose draws to
                reproduce, or the ``np.random.RandomState`` to draw from (advanced).

        Raises:
            ValueError: On a bad scenario or seed.
        """
        scenario = check_scenario(scenario)
        if scenario.is_paper:
            return None
        if isinstance(seed, np.random.RandomState):
            rng = seed
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and 0 <= seed < 2**32:
            rng = np.random.RandomState(int(seed))
        else:
            raise ValueError(f"seed must be an int in [0, 2**32) or a np.random.RandomState, got {seed!r}")
        actions = _check_actions(actions)
        rest = self._rest[0]
        return [scenario.perturb(action_to_command(a, self.start_positions)[0], self.scene, rest, rng)
                for a in actions.numpy()]

    def _models(
        self, perturbations: Sequence[PushPerturbation] | None, sensed: bool = False
    ) -> mujoco.MjModel | list[mujoco.MjModel]:
        """The model of each push: the scene's (with the pose sensors if ``sensed``), or a copy with the push's friction where it differs."""
        base = self._sensed if sensed else self._model
        if perturbations is None:
            return base
        nominal = float(self.scene.polyflap.friction)
        models = []
        for p in perturbations:
            if p.friction == nominal:
                models.append(base)
            else:
                m = copy.copy(base)
                p.apply(m)
                models.append(m)
        return models

    def controls(self, plans: Sequence[push_task.PushPlan]) -> np.ndarray:
        """Each plan's servo targets, held for every physics substep of their control step [n, 91 * substeps, 6]."""
        targets = np.stack([p.joint_targets for p in plans])  # [n, 91, 6]: step k holds joint_targets[k]
        return np.repeat(targets, self.substeps, axis=1)

    def simulate(
        self, state0: np.ndarray, control: np.ndarray, state: np.ndarray | None = None,
        models: mujoco.MjModel | Sequence[mujoco.MjModel] | None = None, chunk_size: int | None = None,
    ) -> np.ndarray:
        """The physics alone: ``mujoco.rollout`` of these initial states and controls; the states after every substep.

        ``models``: the scene's model (default) or one model per push. ``chunk_size``: pushes per job
        of the rollout's threads (``None``: ``mujoco.rollout``'s default; 1 balances the threads best).
        """
        if chunk_size is not None:
            chunk_size = _positive_int(chunk_size, "chunk_size")
        n, nstep = control.shape[:2]
        if state is None or state.shape[0] < n:
            state = np.empty((n, nstep, self._nstate))
        out = state[:n]
        if self._pool is None:
            self._pool = mujoco.rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)
        self._pool.rollout(self._model if models is None else models, self._datas, state0, control, state=out,
                           chunk_size=chunk_size)
        return out

    def _simulate_sensed(
        self, stream: int, state0: np.ndarray, control: np.ndarray, buffers: tuple[np.ndarray, np.ndarray],
        models: mujoco.MjModel | Sequence[mujoco.MjModel],
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`simulate` on the model with the pose sensors (``models`` from ``_models(..., sensed=True)``),
        on the calling thread with stream ``stream``'s MjData: the states and the sensors' readings after
        every substep, into ``buffers`` (states, sensordata)."""
        n = control.shape[0]
        state, sensordata = buffers[0][:n], buffers[1][:n]
        pool, datas = self._streams[stream]
        pool.rollout(models, datas, state0, control, state=state, sensordata=sensordata)
        return state, sensordata

    def _poses_of_states(self, states: np.ndarray) -> np.ndarray:
        """The pose sensors' readings [M, 24] of full physics states [M, nstate], by ``mj_kinematics``."""
        m, d = self._model, self._scratch
        out = np.empty((len(states), 2 * _POSE_WIDTH))
        s, b = self._site, self._body
        for j in range(len(states)):
            mujoco.mj_setState(m, d, states[j], _FULL)
            mujoco.mj_kinematics(m, d)
            for at, pos, mat in ((0, d.site_xpos[s], d.site_xmat[s]), (_POSE_WIDTH, d.xpos[b], d.xmat[b])):
                out[j, at: at + 3] = pos
                out[j, at + 3: at + _POSE_WIDTH] = mat.reshape(3, 3).T.ravel()  # the columns, as the axis sensors
        return out

    def read(
        self, plans: Sequence[push_task.PushPlan], states: np.ndarray, sensordata: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """The 30 Hz observations of simulated pushes, as the task emits them ([n, 91, ...] float32).

        Args:
            plans: the pushes' plans.
            states: the states after every substep [n, 91 * substeps, nstate] (:meth:`simulate`).
            sensordata: the pose sensors' readings after every substep (the batch path's
                rollout records them), or None: the poses are then computed from the
                states by ``mj_kinematics`` (the same numbers, one Python call per control step).
        """
        n, steps = len(plans), push_task.EPISODE_STEPS
        sub = self.substeps
        picked = states[:n, sub - 1 :: sub]  # the state after each control step [n, 91, nstate]
        if picked.shape[1] != steps:
            raise RuntimeError(f"expected {steps} control steps in the rollout, got {picked.shape[1]}")
        # mujoco.rollout stops a rollout whose warning counters rose and repeats its last state: time stops.
        stalled = np.nonzero(states[:n, -1, 0] <= states[:n, -2, 0])[0]
        if len(stalled):
            raise _Diverged(stalled.tolist())
        if sensordata is None:
            poses = self._poses_of_states(picked.reshape(n * steps, self._nstate)).reshape(n, steps, -1)
        else:
            # mj_step computes the sensors in mj_forward, before it integrates: the readings of
            # substep t are those of the state after substep t - 1. The state after control step k
            # (substep (k + 1) * sub - 1) is read at substep (k + 1) * sub; the last one has no
            # next substep and is computed from its state.
            last = self._poses_of_states(picked[:, -1])
            poses = np.concatenate([sensordata[:n, sub::sub], last[:, None]], axis=1)
        site_pos, site_mat = _frame_rows(poses[..., :_POSE_WIDTH].reshape(n * steps, _POSE_WIDTH))
        body_pos, body_mat = _frame_rows(poses[..., _POSE_WIDTH:].reshape(n * steps, _POSE_WIDTH))
        qpos = picked[..., self._qpos_at: self._qpos_at + self._model.nq].reshape(n * steps, self._model.nq)
        angles = np.concatenate([_euler_rows(site_mat), _euler_rows(body_mat)], -1).reshape(n, steps, 6)
        prev = np.broadcast_to(np.concatenate(self._reset_angles), (n, 6))
        for k in range(steps):  # in time, as the task unwraps them (elementwise: both frames at once)
            angles[:, k] = prev = unwrap_angles(angles[:, k], prev)
        eff_ang, flap_ang = angles[..., :3], angles[..., 3:]
        obs = {
            "effector_pose": np.concatenate([site_pos.reshape(n, steps, 3), eff_ang], -1).astype(np.float32),
            "polyflap_pose": np.concatenate([body_pos.reshape(n, steps, 3), flap_ang], -1).astype(np.float32),
            "joint_angles": qpos[:, self._arm_qpos].reshape(n, steps, 6).astype(np.float32),
        }
        command = np.stack([p.motor_command.astype(np.float32) for p in plans])
        obs["motor_command"] = np.repeat(command[:, None], steps, axis=1)
        target = np.stack([np.concatenate([p.path, np.broadcast_to(p.start_pose[3:], (steps, 3))], -1) for p in plans])
        obs["effector_target"] = target.astype(np.float32)
        return obs

    def _trajectories(self, actions: torch.Tensor, obs: dict[str, np.ndarray]) -> TensorDict:
        """The TensorDict [n, 91] of ``env.rollout(91, HoldCommand(action))``, stacked."""
        n, steps = actions.shape[0], push_task.EPISODE_STEPS
        nxt = {k: torch.from_numpy(v) for k, v in obs.items()}
        root = {}
        for k, v in nxt.items():
            first = torch.from_numpy(self._reset_obs[k]).expand(n, 1, *v.shape[2:])
            root[k] = torch.cat([first, v[:, :-1]], 1)
        false = torch.zeros(n, steps, 1, dtype=torch.bool)
        last = false.clone()
        last[:, -1] = True
        is_init = false.clone()
        is_init[:, 0] = True
        nxt.update({"done": last, "terminated": last.clone(), "truncated": false.clone(), "is_init": false.clone(),
                    "reward": torch.zeros(n, steps, 1)})
        root.update({"action": actions[:, None].expand(n, steps, 2).clone(), "done": false.clone(),
                     "terminated": false.clone(), "truncated": false.clone(), "is_init": is_init, "next": nxt})
        return TensorDict(root, batch_size=[n, steps], device="cpu")

    def blank_trajectory(self) -> TensorDict:
        """A trajectory [91] with :meth:`rollout`'s keys, shapes and dtypes, every entry zero."""
        steps = push_task.EPISODE_STEPS
        obs = {k: np.zeros((1, steps, *v.shape), v.dtype) for k, v in self._reset_obs.items()}
        return self._trajectories(torch.zeros(1, 2), obs)[0].zero_()

    # ------------------------------------------------------------------ all of it
    def rollout(
        self, actions, *, progress: bool = False, perturbations: Sequence[PushPerturbation] | None = None
    ) -> TensorDict:
        """Simulate pushes: ``actions`` [N, 2] (:func:`curio.envs.actions_for`) to trajectories [N, 91].

        Planning the next chunks and reading the previous one overlap the
        current chunk's rollout (which releases the GIL). New pushes are
        planned about 64 at a time (each thread's first call alone), ahead of their rollouts.
        A batch of one rollout call (at most ``ceil(chunk_size / nthread)`` pushes)
        has nothing to overlap and runs on the calling thread.

        Args:
            actions: the pushes' actions [N, 2].
            progress: show a progress bar.
            perturbations: a scenario's perturbation of each push
                (:meth:`perturbations`), or None (the paper's pushes).

        Raises:
            ValueError: actions of the wrong shape, non-finite or outside [-1, 1],
                or perturbations that are not one per push.
            RuntimeError: the simulator is closed, or MuJoCo warned during a push.
        """
        if self._closed:
            raise RuntimeError("this PushSimulator is closed")
        actions = _check_actions(actions)
        if perturbations is not None:
            perturbations = list(perturbations)
            if len(perturbations) != len(actions) or not all(isinstance(p, PushPerturbation) for p in perturbations):
                raise ValueError(f"perturbations must be one PushPerturbation per push ({len(actions)}), "
                                 f"got {len(perturbations)} items")
            for p, a in zip(perturbations, actions.numpy()):
                if p.position != action_to_command(a, self.start_positions)[0]:
                    raise ValueError(f"perturbations must match the pushes' start positions: one for position "
                                     f"{p.position} is given for a push from {action_to_command(a, self.start_positions)[0]}")
        n = len(actions)
        commands = [action_to_command(a, self.start_positions) for a in actions.numpy()]
        size = -(-self.chunk_size // self.nthread)  # pushes per rollout call; each thread runs one call at a time
        units = [(lo, min(lo + size, n)) for lo in range(0, n, size)]
        ahead = max(1, _PLAN_AHEAD // size)  # units planned together
        nstep = push_task.EPISODE_STEPS * self.substeps
        rows = min(size, n)
        buffers = [(np.empty((rows, nstep, self._nstate)), np.empty((rows, nstep, self._sensed.nsensordata)))
                   for _ in range(min(self.nthread + 1, len(units)))]  # one spare: a thread never waits for a read
        results: list[dict[str, np.ndarray] | None] = [None] * len(units)
        bar = tqdm(total=n, desc="pushes", unit="push", disable=not progress)
        planner = self._task.planner

        cpu = self.cpu_seconds

        def prepare(k: int):
            lo, hi = units[k]
            t = time.thread_time()
            # The first unit of each thread alone (every thread starts as soon as it can), then `ahead` units at a time.
            if k < self.nthread or (k - self.nthread) % ahead == 0:
                planner.plan_many(commands[lo: units[min(k + (1 if k < self.nthread else ahead), len(units)) - 1][1]])
            plans = planner.plan_many(commands[lo:hi])  # from the planner's cache
            t, cpu["plan"] = time.thread_time(), cpu["plan"] + time.thread_time() - t
            pert = perturbations[lo:hi] if perturbations is not None else None
            out = plans, self.initial_states(plans, pert), self.controls(plans), self._models(pert, sensed=True)
            cpu["setup"] += time.thread_time() - t
            return out

        def simulate(*args):
            t = time.thread_time()
            return self._simulate_sensed(*args), time.thread_time() - t

        running: dict[concurrent.futures.Future, tuple[int, int, int, list]] = {}
        free_streams, free_buffers = list(range(self.nthread)), list(range(len(buffers)))
        pipe = {"next": 0, "ready": None}  # the next unit to start, and its prepared inputs

        def launch() -> None:
            """Start the prepared units on the idle threads, preparing the next one after each (overlapping them)."""
            while pipe["ready"] is not None and free_streams and free_buffers:
                k, (plans, state0, ctrl, models) = pipe["next"], pipe["ready"]
                stream, b = free_streams.pop(), free_buffers.pop()
                running[self._executor.submit(simulate, stream, state0, ctrl, buffers[b], models)] = (
                    k, stream, b, plans)
                pipe["next"] = k + 1
                pipe["ready"] = prepare(k + 1) if k + 1 < len(units) else None

        def read(k: int, plans: list, outputs: tuple, seconds: float) -> None:
            cpu["rollout"] += seconds
            t = time.thread_time()
            try:
                results[k] = self.read(plans, *outputs)
            except _Diverged as e:
                raise _Diverged(e.pushes, offset=units[k][0]) from None
            cpu["read"] += time.thread_time() - t
            cpu["pushes"] += len(plans)
            bar.update(len(plans))

        inline = len(units) == 1  # one rollout call, nothing to overlap it with: on this thread (no hand-over to wait for)
        if inline:
            plans, state0, ctrl, models = prepare(0)
            try:
                read(0, plans, *simulate(0, state0, ctrl, buffers[0], models))
            finally:
                bar.close()
        # Each of the nthread threads runs one rollout call (size pushes) after another, not one call spread over
        # all threads: a call ends with its slowest push, and pushes differ 3x in cost (contacts), so a shared call
        # leaves threads idle at its end; here a thread idles only at the end of the whole batch.
        try:
            pipe["ready"] = None if inline else prepare(0)
            launch()
            while running:
                done, _ = concurrent.futures.wait(running, return_when=concurrent.futures.FIRST_COMPLETED)
                finished = sorted((running.pop(f), f) for f in done)
                free_streams.extend(info[1] for info, _ in finished)
                launch()  # the idle threads first (a spare buffer is free), then read
                for (k, _, b, plans), f in finished:
                    read(k, plans, *f.result())  # overlaps the running rollouts
                    free_buffers.append(b)
                launch()
        finally:
            concurrent.futures.wait(running)  # no rollout is left writing into this call's buffers
            bar.close()
        t = time.thread_time()
        obs = {key: np.concatenate([r[key] for r in results]) for key in _OBS_KEYS}
        for i, p in enumerate(perturbations or ()):
            if p.pose_noise is not None:  # as the task observes them: float32 pose + float32 noise
                obs["polyflap_pose"][i] += p.pose_noise
        out = self._trajectories(actions, obs)
        cpu["assemble"] += time.thread_time() - t
        return out


_SIMULATORS: list[PushSimulator] = []


@functools.lru_cache(maxsize=4)
def _cached_simulator(scene: SceneSpec, start_positions: tuple[int, ...], nthread: int, chunk_size: int) -> PushSimulator:
    sim = PushSimulator(start_positions=start_positions, scene=scene, nthread=nthread, chunk_size=chunk_size)
    _SIMULATORS.append(sim)
    del _SIMULATORS[:-4]  # the ones the cache may still hold
    return sim


def clear_simulators() -> None:
    """Close and forget the simulators :func:`rollout_pushes` keeps (and with them their cached plans)."""
    for sim in list(_SIMULATORS):
        sim.close()
    _SIMULATORS.clear()
    _cached_simulator.cache_clear()


def rollout_pushes(
    actions,
    *,
    start_positions: Sequence[int] | None = None,
    scene: SceneSpec | None = None,
    nthread: int = 1,
    chunk_size: int = 16,
    progress: bool = False,
    scenario: Scenario | str | None = None,
    seed: int | None = None,
    perturbations: Sequence[PushPerturbation] | None = None,
) -> TensorDict:
    """Simulate pushes with a :class:`PushSimulator` kept for the scene (its plans stay cached).

    In a scenario other than the paper's, the pushes are perturbed as
    ``make_push_env(seed=seed, scenario=scenario)`` perturbs the same pushes
    made one after another (``seed`` is then required), or by the given
    ``perturbations`` (one per push, :meth:`PushSimulator.perturbations`).

    The simulator of each (scene, start positions, threads, chunk size) is
    built once per process and reused (a few are kept), so that repeated
    calls, in a worker process or a Ray task, plan each command once.

    Examples:
        >>> from curio.envs import actions_for, make_push_env, HoldCommand, rollout_pushes
        >>> import torch
        >>> action = actions_for([17], [75.0])
        >>> batch = rollout_pushes(action)
        >>> push = make_push_env().rollout(91, HoldCommand(action[0]))
        >>> torch.equal(batch[0]["next", "polyflap_pose"], push["next", "polyflap_pose"])
        True
    """
    scene = scene or SceneSpec()
    if not isinstance(scene, SceneSpec):
        raise TypeError(f"scene must be a SceneSpec, got {type(scene).__name__}")
    sim = _cached_simulator(scene, check_start_positions(start_positions),
                            _positive_int(nthread, "nthread"), _positive_int(chunk_size, "chunk_size"))
    if not check_scenario(scenario).is_paper:
        if perturbations is not None:
            raise ValueError("give a scenario (with its seed) or perturbations, not both")
        if seed is None:
            raise ValueError("seed is required with a scenario other than the paper's (its draws reproduce make_push_env(seed=seed))")
        perturbations = sim.perturbations(actions, scenario, seed)
    return sim.rollout(actions, progress=progress, perturbations=perturbations)
