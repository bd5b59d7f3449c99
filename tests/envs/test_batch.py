"""The batch path: whole pushes in mujoco.rollout's threads equal the TorchRL environment's, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from curio.envs import (
    EPISODE_STEPS,
    HoldCommand,
    PushSimulator,
    SceneSpec,
    action_to_command,
    actions_for,
    classify_outcomes,
    make_push_env,
    rollout_pushes,
    sample_commands,
)


def _env_pushes(actions: torch.Tensor, **env_kwargs) -> torch.Tensor:
    env = make_push_env(**env_kwargs)
    return torch.stack([env.rollout(EPISODE_STEPS, HoldCommand(a)) for a in actions])


def _assert_identical(ref, out) -> None:
    keys = sorted(ref.keys(True, True), key=str)
    assert keys == sorted(out.keys(True, True), key=str)
    assert ref.batch_size == out.batch_size and ref.device == out.device
    for key in keys:
        a, b = ref.get(key), out.get(key)
        assert a.dtype == b.dtype and a.shape == b.shape, key
        assert torch.equal(a, b), f"{key}: max difference {(a.double() - b.double()).abs().max()}"


def test_batch_trajectories_equal_the_environments_bit_for_bit(push_env):
    positions, thetas = sample_commands(5, seed=11)
    positions, thetas = [17, 5, *positions], [90.0, 90.0, *thetas]  # a flip and a slide among them
    actions = actions_for(positions, thetas)
    ref = torch.stack([push_env.rollout(EPISODE_STEPS, HoldCommand(a)) for a in actions])
    with PushSimulator(nthread=2, chunk_size=3) as sim:  # chunks of 3: the pipeline runs several rollouts
        out = sim.rollout(actions)
    _assert_identical(ref, out)
    assert classify_outcomes(out)[:2] == ["flip", "slide"]
    # The poses move in time (a real simulation), and the angles are unwrapped: no 2 pi jumps.
    flap = out["next", "polyflap_pose"]
    assert (flap[:, -1, :3] - flap[:, 0, :3]).abs().max() > 0.01
    assert (flap[:, 1:, 3:] - flap[:, :-1, 3:]).abs().max() < 1.0


def test_batch_matches_other_scenes_and_start_positions():
    scene = SceneSpec(physics_timestep=1 / 1200, table_friction=0.3)
    allowed = [3, 12, 16]
    positions, thetas = sample_commands(3, seed=2, start_positions=allowed, whole_degrees=False)
    actions = actions_for(positions, thetas, allowed)
    ref = _env_pushes(actions, scene=scene, start_positions=allowed)
    out = rollout_pushes(actions, scene=scene, start_positions=allowed)
    _assert_identical(ref, out)


def test_threads_and_chunks_do_not_change_the_result():
    positions, thetas = sample_commands(5, seed=4)
    actions = actions_for(positions, thetas)
    one = rollout_pushes(actions, nthread=1, chunk_size=5)
    with PushSimulator(nthread=2, chunk_size=2) as sim:
        cache = sim._task.planner._plans  # (position, theta) -> PushPlan
        assert not cache
        two = sim.rollout(actions)
        planned = dict(cache)
        again = sim.rollout(actions[3:])
        cpu = dict(sim.cpu_seconds)
        # the first call planned each push once; the second planned nothing new: the very same plans
        assert set(planned) == {action_to_command(a) for a in actions} and len(planned) == len(set(zip(positions, thetas)))
        assert set(cache) == set(planned) and all(cache[k] is plan for k, plan in planned.items())
    _assert_identical(one, two)
    _assert_identical(one[3:], again)
    # the profile counts every push and every phase
    assert cpu["pushes"] == 7 and min(cpu[k] for k in ("plan", "setup", "rollout", "read", "assemble")) > 0


def test_physics_only_stage_gives_every_substep():
    with PushSimulator(chunk_size=4) as sim:
        actions = actions_for([17], [90.0])
        plans = sim.plans(actions)
        states = sim.simulate(sim.initial_states(plans), sim.controls(plans))
        assert states.shape[:2] == (1, EPISODE_STEPS * sim.substeps)
        assert sim.substeps == round((1 / 30) / SceneSpec().physics_timestep)
        # time advances by one physics step per substep
        assert states[0, -1, 0] == pytest.approx(EPISODE_STEPS / 30.0)
        obs = sim.read(plans, states)
        assert obs["polyflap_pose"].shape == (1, EPISODE_STEPS, 6)


@pytest.mark.parametrize(
    "actions, error",
    [
        (torch.zeros(3), ValueError),
        (torch.zeros(0, 2), ValueError),
        (torch.tensor([[0.0, float("nan")]]), ValueError),
        (torch.tensor([[1.5, 0.0]]), ValueError),
        ("0 0", TypeError),
        (torch.zeros(1, 2, dtype=torch.bool), TypeError),
    ],
)
def test_bad_actions_are_refused(actions, error):
    with pytest.raises(error, match="actions"):
        rollout_pushes(actions)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="nthread"):
        PushSimulator(nthread=0)
    with pytest.raises(ValueError, match="chunk_size"):
        PushSimulator(chunk_size=2.5)
    with pytest.raises(TypeError, match="scene"):
        rollout_pushes(torch.zeros(1, 2), scene={"physics_timestep": 0.001})
    sim = PushSimulator()
    sim.close()
    sim.close()
    with pytest.raises(RuntimeError, match="closed"):
        sim.rollout(torch.zeros(1, 2))


def test_planning_many_pushes_at_once_equals_planning_each_alone():
    """The batched IK (numpy algebra over the rows) and the one-push IK (Python floats) agree bit for bit."""
    from curio.envs.push import PushPlanner, load

    env = load()
    commands = list(zip(*sample_commands(12, seed=9, whole_degrees=False)))
    together = PushPlanner(env.physics.model.ptr, SceneSpec()).plan_many(commands + commands[:3])
    alone = PushPlanner(env.physics.model.ptr, SceneSpec())
    for plan, (position, theta) in zip(together, commands + commands[:3]):
        single = alone.plan(position, theta)
        assert (plan.position, plan.theta_deg) == (position, theta)
        assert (plan.joint_targets == single.joint_targets).all() and (plan.path == single.path).all()
    # the plan follows the line: the fingertip reaches each commanded point
    ik = alone.ik
    tip = np.stack([ik.site_pose(q[:5])[0] for q in together[0].joint_targets[1:]])
    assert np.abs(tip - together[0].path[1:]).max() < 2e-3


def test_distractor_pushes_on_the_batch_path_equal_the_environments_draw_for_draw():
    """Every sector, unlearnable pushes among them: the per-push draws (friction, start pose) of
    make_push_env(seed=s, scenario="distractor") in push order are reproduced by the batch path."""
    from curio.envs import Scenario, collect_pushes

    positions = [1, 2, 3, 4, 16, 5, 10, 18]
    thetas = [90.0, 80.0, 100.0, 70.0, 110.0, 95.0, 85.0, 75.0]
    actions = actions_for(positions, thetas)
    ref = _env_pushes(actions, seed=7, scenario="distractor")
    with PushSimulator(nthread=2, chunk_size=3) as sim:
        perturbations = sim.perturbations(actions, "distractor", 7)
        out = sim.rollout(actions, perturbations=perturbations)
    _assert_identical(ref, out)
    _assert_identical(ref, collect_pushes(positions, thetas, num_workers=1, progress=False, scenario="distractor",
                                          scenario_seed=7, chunk_size=5))
    # The unlearnable pushes were perturbed (another seed, other poses), the learnable ones not.
    other = rollout_pushes(actions, scenario=Scenario.distractor(), seed=8)
    unl = [i for i, p in enumerate(positions) if p in (1, 4, 16, 10)]
    learn = [i for i, p in enumerate(positions) if p in (2, 5)]
    assert not torch.equal(other["next", "polyflap_pose"][unl], out["next", "polyflap_pose"][unl])
    assert torch.equal(other["next", "polyflap_pose"][learn], out["next", "polyflap_pose"][learn])
    assert {p.sector for p in perturbations} == {"learnable", "unlearnable", "trivial"}
    # The unlearnable observations carry their noise on both paths (and only theirs do).
    assert all((p.pose_noise is not None) == (p.sector == "unlearnable") for p in perturbations)
    clean = rollout_pushes(actions, scenario=Scenario.distractor(observation_noise=(0.0, 0.0)), seed=7)
    for i, p in enumerate(perturbations[:3]):  # up to the second unlearnable push (the noise draws shift the rest)
        diff = out["next", "polyflap_pose"][i] - clean["next", "polyflap_pose"][i]
        assert torch.allclose(diff, torch.as_tensor(p.pose_noise) if p.pose_noise is not None else torch.zeros(()),
                              atol=1e-6, rtol=0), i
    with pytest.raises(ValueError, match="seed is required"):
        rollout_pushes(actions, scenario="distractor")
    with pytest.raises(ValueError, match="scenario_seed"):
        collect_pushes(positions, thetas, num_workers=1, progress=False, scenario="distractor")
    with pytest.raises(ValueError, match="perturbations must match"):
        rollout_pushes(actions[1:], perturbations=perturbations[:-1])


def test_a_distractor_dataset_records_its_scenario(tmp_path):
    from curio.envs import collect_dataset, load_dataset_metadata

    data = collect_dataset(6, seed=3, out=tmp_path / "d", num_workers=1, progress=False, scenario="distractor")
    meta = load_dataset_metadata(tmp_path / "d")
    assert meta["scenario"]["name"] == "distractor" and meta["scenario"]["unlearnable_positions"] == [1, 4, 7, 10, 13, 16]
    collect_dataset(2, seed=3, out=tmp_path / "p", num_workers=1, progress=False)
    assert "scenario" not in load_dataset_metadata(tmp_path / "p")
    env = make_push_env(seed=3, scenario="distractor")
    ref = torch.stack([env.rollout(EPISODE_STEPS, HoldCommand(a)) for a in data["action"][:, 0]])
    assert torch.equal(ref["next", "polyflap_pose"], data["next", "polyflap_pose"])


def test_pose_sensors_change_no_state_and_read_the_kinematics_poses():
    """The batch path reads the poses from sensors added to its rollout model: the states are those of
    the scene without them, bit for bit, and the poses those mj_kinematics gives from the states."""
    import mujoco

    from curio.envs._batch import _with_pose_sensors
    from curio.envs._scene import build_mjcf

    actions = actions_for([17, 5, 9], [90.0, 90.0, 63.5])  # a flip, a slide and another push
    with PushSimulator(nthread=2) as sim:
        plans = sim.plans(actions)
        state0, control = sim.initial_states(plans), sim.controls(plans)
        plain = sim.simulate(state0, control)
        # one push per thread job (the benchmark's ceiling) changes which thread runs a push, not its states
        assert np.array_equal(sim.simulate(state0, control, chunk_size=1), plain)
        with pytest.raises(ValueError, match="chunk_size must be a positive integer"):
            sim.simulate(state0, control, chunk_size=0)
        nstep = control.shape[1]
        buffers = (np.empty((3, nstep, plain.shape[-1])), np.empty((3, nstep, 24)))
        states, sensordata = sim._simulate_sensed(0, state0, control, buffers, sim._models(None, sensed=True))
        assert np.array_equal(states, plain)
        # sensordata of substep t describes the state after substep t - 1 (sensors come before integration)
        for t in (1, 2, sim.substeps, nstep - 1):
            expected = sim._poses_of_states(states[:, t - 1])
            assert np.array_equal(sensordata[:, t], expected), t
        by_sensors = sim.read(plans, states, sensordata)
        by_kinematics = sim.read(plans, states)
    assert by_sensors.keys() == by_kinematics.keys()
    for key in by_sensors:
        assert np.array_equal(by_sensors[key], by_kinematics[key]), key
    # the sensors see the rotation: the polyflap of the flip turns over its fold
    assert abs(by_sensors["polyflap_pose"][0, -1, 4] - by_sensors["polyflap_pose"][0, 0, 4]) > 1.0
    xml = build_mjcf()
    assert mujoco.MjModel.from_xml_string(_with_pose_sensors(xml)).nsensordata == 24
    with pytest.raises(ValueError, match="no <sensor> section"):
        _with_pose_sensors(_with_pose_sensors(xml))


def _reference_solve_many(ik, targets: np.ndarray, q_init: np.ndarray, iterations: int) -> np.ndarray:
    """DifferentialIK.solve_many as first written (indexing MuJoCo's arrays row by row), the reference of its bits."""
    import mujoco

    m, d = ik.model, mujoco.MjData(ik.model)
    q = np.array(q_init, dtype=np.float64)
    pos, jacs, active = np.empty((len(q), 3)), np.zeros((len(q), 3, m.nv)), np.arange(len(q))
    for _ in range(iterations):
        if not len(active):
            break
        for i in active:
            d.qpos[ik._qadr] = q[i]
            mujoco.mj_kinematics(m, d)
            pos[i] = d.site_xpos[ik._site_id]
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, jacs[i], None, ik._site_id)
        jac, err, q_old = jacs[active][:, :, ik._dadr], targets[active] - pos[active], q[active]
        if len(active) >= 6:
            q_new = ik._dls_steps(jac, err, q_old)
        else:
            q_new = np.array([ik._dls_step(jac[r].tolist(), err[r].tolist(), q_old[r].tolist()) for r in range(len(active))])
        q[active] = q_new
        active = active[~(np.abs(q_new - q_old).max(axis=1) < 1e-7)]
    return q


def test_plans_equal_the_reference_ik_on_a_grid_of_commands():
    """Every start position, whole and fractional degrees, in groups of several sizes: the planner's
    servo targets are those of the reference IK loop, bit for bit."""
    from curio.envs.push import PUSH_LENGTH, PUSH_STEPS, PushPlanner, load
    from curio.envs._commands import push_direction

    env = load()
    commands = [(p, t) for p in range(1, 19) for t in (60.0, 77.0, 90.0, 119.5)]
    planner = PushPlanner(env.physics.model.ptr, SceneSpec())
    plans = planner.plan_many(commands[:5]) + planner.plan_many(commands[5:])  # 5 rows: the Python-float algebra
    ik = planner.ik
    for group in (slice(0, 5), slice(5, None)):
        cmds = commands[group]
        start_q = np.stack([planner.start(p)[0] for p, _ in cmds])
        start_xyz = np.stack([planner.start(p)[1][:3] for p, _ in cmds])
        direction = np.stack([push_direction(p, t, planner.scene.polyflap) for p, t in cmds])
        q = start_q[:, :5]
        for k in range(1, PUSH_STEPS + 1):
            q = _reference_solve_many(ik, start_xyz + PUSH_LENGTH * (k / PUSH_STEPS) * direction, q, 4)
            for plan, row in zip(plans[group], q):
                assert np.array_equal(plan.joint_targets[k, :5], row), (plan.position, plan.theta_deg, k)
    assert all(np.array_equal(p.joint_targets[0], planner.start(p.position)[0]) for p in plans)


def test_ik_with_joints_out_of_model_order_solves_the_same():
    """DifferentialIK's joints need not be contiguous in qpos (another path through the row loop)."""
    from curio.envs._kinematics import DifferentialIK
    from curio.envs.push import load

    model = load().physics.model.ptr
    joints = ("j2_shoulder", "j1_base_yaw", "j3_elbow", "j4_wrist_pitch", "j5_wrist_roll")
    ik = DifferentialIK(model, joints=joints)
    assert not isinstance(ik._qsel, slice)
    q0 = np.array([[0.4, 0.7, 1.2, 1.4, 0.0]] * 8) + np.linspace(0, 0.1, 8)[:, None]
    targets = np.stack([ik.site_pose(q)[0] for q in q0]) + [0.0, 0.01, -0.01]
    q = ik.solve_many(targets, q0, iterations=4)
    assert np.array_equal(q, _reference_solve_many(ik, targets, q0, 4))
    assert np.abs(np.stack([ik.site_pose(r)[0] for r in q]) - targets).max() < 1e-4


def test_planning_ahead_in_groups_does_not_change_the_pushes(monkeypatch):
    """Pushes planned a few chunks ahead (here groups of 4 pushes across chunks of 2) equal those
    planned chunk by chunk in one rollout call, and every push's plan is its own command's."""
    from curio.envs import _batch

    actions = actions_for(*sample_commands(9, seed=21, whole_degrees=False))
    with PushSimulator(nthread=2, chunk_size=9) as sim:
        one = sim.rollout(actions)
    monkeypatch.setattr(_batch, "_PLAN_AHEAD", 4)
    with PushSimulator(nthread=2, chunk_size=2) as sim:
        grouped = sim.rollout(actions)
        assert len(sim._task.planner._plans) == 9
    _assert_identical(one, grouped)


def test_a_push_whose_physics_diverges_is_reported_by_its_index_and_the_simulator_goes_on(monkeypatch):
    """A push MuJoCo warns about (here: started with an absurd arm velocity) stops the rollout with an
    error naming it among all the pushes; the other threads' rollouts are waited for, and the simulator
    then simulates the same pushes as before."""
    actions = actions_for([17, 5, 9, 12, 3], [90.0, 90.0, 70.0, 100.0, 80.0])
    with PushSimulator(nthread=2, chunk_size=2) as sim:  # rollout calls of one push each
        good = sim.rollout(actions)
        honest = sim.initial_states

        def hostile(plans, perturbations=None):
            out = honest(plans, perturbations)
            if any(p.position == 12 for p in plans):
                out[:, 1 + sim._model.nq] = 1e12  # the first joint's velocity: MuJoCo's bad-qvel warning
            return out

        monkeypatch.setattr(sim, "initial_states", hostile)
        with pytest.raises(RuntimeError, match=r"pushes \[3\] of this batch"):
            sim.rollout(actions)
        monkeypatch.undo()
        _assert_identical(good, sim.rollout(actions))


def test_one_rollout_call_runs_on_the_calling_thread_with_the_same_numbers_and_errors(monkeypatch):
    """A batch of one rollout call (here one push) is simulated on the calling thread, not handed to the pool;
    the numbers and a divergence's report are those of the pooled path."""
    actions = actions_for([5], [90.0])
    with PushSimulator(nthread=2, chunk_size=4) as pooled:
        ref = pooled.rollout(actions_for([5, 17, 9], [90.0, 90.0, 70.0]))[:1]
    with PushSimulator() as sim:
        def refuse(*args, **kwargs):
            raise AssertionError("handed to the thread pool")

        monkeypatch.setattr(sim._executor, "submit", refuse)
        _assert_identical(ref, sim.rollout(actions))
        honest = sim.initial_states

        def hostile(plans, perturbations=None):
            out = honest(plans, perturbations)
            out[:, 1 + sim._model.nq] = 1e12
            return out

        monkeypatch.setattr(sim, "initial_states", hostile)
        with pytest.raises(RuntimeError, match=r"pushes \[0\] of this batch"):
            sim.rollout(actions)
        monkeypatch.setattr(sim, "initial_states", honest)
        _assert_identical(ref, sim.rollout(actions))
