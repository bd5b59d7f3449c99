"""The pushing scene, task and TorchRL environment: specs, physics, determinism, errors."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from curio.envs import (
    EPISODE_STEPS,
    CommandSchedule,
    HoldCommand,
    PolyflapSpec,
    SceneSpec,
    action_to_command,
    actions_for,
    build_mjcf,
    classify_outcome,
    command_to_action,
    make_push_env,
    push_task_of,
    start_position_xyz,
)
from curio.envs.push import PUSH_LENGTH, load

# Element types that are containers or settings and carry no name in MJCF.
_UNNAMED_TAGS = {"mujoco", "compiler", "option", "visual", "global", "default", "asset", "worldbody", "contact", "actuator"}


def _push(env, position, theta):
    return env.rollout(EPISODE_STEPS + 5, HoldCommand(command_to_action(position, theta)))


def test_every_mjcf_element_is_named():
    root = ET.fromstring(build_mjcf())
    defaults = {id(el) for d in root.iter("default") for el in d.iter()}  # attribute defaults, not elements
    elements = [el for el in root.iter() if id(el) not in defaults and el.tag not in _UNNAMED_TAGS]
    assert len(elements) > 30
    assert [el.tag for el in elements if not el.get("name")] == []
    names = [el.get("name") for el in root.iter() if el.get("name")]
    assert len(names) == len(set(names)), "names must be unique"


def test_scene_has_katana_like_arm_and_polyflap():
    spec = SceneSpec()
    model = mujoco.MjModel.from_xml_string(build_mjcf(spec))
    hinges = [model.joint(i).name for i in range(model.njnt) if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
    assert len(hinges) == 6 and model.nu == 6
    assert model.geom("fingertip").size[0] == pytest.approx(0.015)
    lying, standing = model.geom("lying_flap").size, model.geom("standing_flap").size
    assert sorted(lying.tolist()) == pytest.approx([0.001, 0.05, 0.05])
    assert sorted(standing.tolist()) == pytest.approx([0.001, 0.05, 0.05])
    assert model.body("polyflap").mass[0] == pytest.approx(spec.polyflap.mass)
    # Only the fingertip of the arm collides.
    arm_geoms = [model.geom(i).name for i in range(model.ngeom) if model.geom_bodyid[i] not in (0, model.body("polyflap").id)]
    colliding = [g for g in arm_geoms if model.geom(g).contype[0] or model.geom(g).conaffinity[0]]
    assert colliding == ["fingertip"]


def test_polyflap_arguments_change_the_scene():
    spec = SceneSpec(polyflap=PolyflapSpec(lying_length=0.14, standing_height=0.08, thickness=0.003, mass=0.1, friction=0.7))
    model = mujoco.MjModel.from_xml_string(build_mjcf(spec))
    assert model.geom("lying_flap").size.tolist() == pytest.approx([0.07, 0.05, 0.0015])
    assert model.geom("standing_flap").size.tolist() == pytest.approx([0.0015, 0.05, 0.04])
    assert model.geom("lying_flap").friction[0] == pytest.approx(0.7)
    assert model.body("polyflap").mass[0] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="fold_angle_deg"):
        PolyflapSpec(fold_angle_deg=180.0)
    with pytest.raises(ValueError, match="thickness"):
        PolyflapSpec(thickness=-0.001)


def test_check_env_specs(push_env):
    check_env_specs(push_env)
    assert push_env.action_spec.shape == (2,)
    assert push_env.observation_spec["polyflap_pose"].dtype == torch.float32


def test_one_push_is_a_rollout_of_91_steps(push_env):
    td = _push(push_env, 5, 90.0)
    assert td.batch_size == (EPISODE_STEPS,)
    assert td["next", "effector_pose"].shape == (EPISODE_STEPS, 6)
    assert td["next", "polyflap_pose"].shape == (EPISODE_STEPS, 6)
    assert td["next", "joint_angles"].shape == (EPISODE_STEPS, 6)
    assert td["next", "terminated"][-1].item() and not td["next", "done"][:-1].any()
    assert td["is_init"][0].item() and not td["is_init"][1:].any()
    # The commanded point travels 0.2 m in 90 steps of 1/30 s.
    target = td["next", "effector_target"][:, :3]
    assert torch.linalg.vector_norm(target[-1] - target[0]).item() == pytest.approx(PUSH_LENGTH, abs=1e-5)
    # The motor command carries e_0 and theta.
    m = td["next", "motor_command"][0]
    assert m[:3].tolist() == pytest.approx(start_position_xyz(5).tolist(), abs=1e-4)
    assert m[6].item() == pytest.approx(math.pi / 2)


def test_observations_come_at_30_hz():
    env = load()
    env.reset()
    action = command_to_action(1, 60.0).numpy()
    times = []
    for _ in range(4):
        env.step(action)
        times.append(env.physics.time())
    assert np.diff(times) == pytest.approx([1 / 30] * 3)
    assert env.physics.model.opt.timestep < 1 / 30


def test_same_command_gives_identical_trajectory():
    a, b = make_push_env(seed=0), make_push_env(seed=1)
    t1, t2, t3 = _push(a, 16, 90.0), _push(a, 16, 90.0), _push(b, 16, 90.0)
    for key in (("next", "polyflap_pose"), ("next", "effector_pose")):
        assert torch.equal(t1[key], t2[key]) and torch.equal(t1[key], t3[key])


def test_low_front_push_slides_and_high_back_push_flips(push_env):
    slide = _push(push_env, 2, 90.0)  # front-down-middle
    flip = _push(push_env, 17, 90.0)  # back-up-middle, from the lying flap's side
    assert classify_outcome(slide) == "slide"
    assert classify_outcome(flip) == "flip"
    p = slide["next", "polyflap_pose"]
    assert (p[-1, 0] - p[0, 0]).item() > 0.1  # pushed along +x by over 10 cm
    assert p[:, 3:5].abs().max().item() < 0.05  # without tipping
    q = flip["next", "polyflap_pose"]
    assert q[-1, 4].item() == pytest.approx(-math.pi / 2, abs=0.1)  # over its fold
    assert torch.diff(q[:, 3:], dim=0).abs().max().item() < 0.5  # unwrapped: no 2 pi jumps


def test_polyflap_left_alone_stays_put():
    env = load()
    env.reset()
    physics = env.physics
    start = physics.polyflap_pose()
    for _ in range(round(3.0 / physics.model.opt.timestep)):
        mujoco.mj_step(physics.model.ptr, physics.data.ptr)
    moved = physics.polyflap_pose() - start
    assert np.linalg.norm(moved[:3]) < 1e-3
    assert np.abs(moved[3:]).max() < math.radians(0.1)


@pytest.mark.parametrize("position,theta", [(1, 60.0), (3, 120.0), (12, 60.0), (15, 60.0)])
def test_fingertip_follows_the_line_when_nothing_is_in_its_way(position, theta):
    env = load()
    env.reset()
    action = command_to_action(position, theta).numpy()
    errors, contacts = [], 0
    for _ in range(EPISODE_STEPS):
        ts = env.step(action)
        contacts += env.physics.fingertip_contacts()
        errors.append(np.linalg.norm(ts.observation["effector_pose"][:3] - ts.observation["effector_target"][:3]))
    assert contacts == 0  # the push misses the polyflap
    assert max(errors) < 0.005


def test_every_start_position_is_reached_exactly(push_env):
    task = push_task_of(push_env)
    for position in range(1, 19):
        _, pose = task.planner.start(position)
        assert np.linalg.norm(pose[:3] - start_position_xyz(position)) < 1e-4


def test_action_encoding_round_trip_and_subsets():
    for position in range(1, 19):
        for theta in (60.0, 77.0, 120.0):
            assert action_to_command(command_to_action(position, theta)) == (position, theta)
    sub = [4, 9, 16]
    assert action_to_command(torch.tensor([-1.0, 0.0]), sub) == (4, 90.0)
    assert action_to_command(torch.tensor([1.0, 0.0]), sub) == (16, 90.0)
    env = make_push_env(start_positions=[16, 17])
    td = env.rollout(EPISODE_STEPS, HoldCommand(torch.tensor([0.9, 0.0])))
    assert td["next", "motor_command"][0, :3].tolist() == pytest.approx(start_position_xyz(17).tolist(), abs=1e-4)


@pytest.mark.parametrize(
    "args,match",
    [((19, 90.0), "position"), ((0, 90.0), "position"), ((5, 130.0), "theta_deg"), ((5, float("nan")), "theta_deg")],
)
def test_bad_commands_raise(args, match):
    with pytest.raises(ValueError, match=match):
        command_to_action(*args)


@pytest.mark.parametrize(
    "action,match",
    [([float("nan"), 0.0], "finite"), ([0.0, 1.5], r"\[-1, 1\]"), ([0.0, 0.0, 0.0], "shape")],
)
def test_bad_actions_raise_in_the_env(push_env, action, match):
    td = push_env.reset()
    td["action"] = torch.zeros(2)
    with pytest.raises(ValueError, match=match):
        action_to_command(torch.tensor(action))
    with pytest.raises(ValueError, match=match):
        HoldCommand(torch.tensor(action))
    if len(action) == 2:
        td["action"] = torch.tensor(action)
        with pytest.raises(ValueError, match=match):
            push_env.step(td)


def test_parallel_env_matches_single_env(push_env):
    actions = actions_for([2, 17], [90.0, 90.0])
    penv = ParallelEnv(2, make_push_env)
    try:
        td = penv.rollout(EPISODE_STEPS, HoldCommand(actions))
    finally:
        penv.close()
    assert td.batch_size == (2, EPISODE_STEPS)
    single = _push(push_env, 17, 90.0)
    assert torch.allclose(td[1]["next", "polyflap_pose"], single["next", "polyflap_pose"])
    assert classify_outcome(td[0]) == "slide" and classify_outcome(td[1]) == "flip"


def test_collector_plays_one_command_per_episode():
    from torchrl.collectors import Collector

    positions, thetas = [2, 17, 8], [80.0, 100.0, 70.0]
    policy = CommandSchedule(actions_for(positions, thetas))
    collector = Collector(make_push_env, policy, frames_per_batch=EPISODE_STEPS * 3, total_frames=EPISODE_STEPS * 3)
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    assert batch.numel() == EPISODE_STEPS * 3
    commands = batch["next", "motor_command"].reshape(-1, 7)
    starts = batch["is_init"].reshape(-1).nonzero().reshape(-1).tolist()
    assert len(starts) == 3
    played = [(round(math.degrees(commands[i, 6].item()), 3), commands[i, :3].tolist()) for i in starts]
    expected = [(t, start_position_xyz(p).tolist()) for p, t in zip(positions, thetas)]
    # The collector's construction-time probe may consume the first command; then the schedule,
    # out of commands, repeats its last one for the third episode.
    for want in (expected, expected[1:] + expected[-1:]):
        if [t for t, _ in played] == [t for t, _ in want]:
            for (_, xyz), (_, want_xyz) in zip(played, want):
                assert xyz == pytest.approx(want_xyz, abs=1e-4)
            break
    else:
        raise AssertionError(f"played thetas {[t for t, _ in played]}, expected {thetas} or {thetas[1:] + thetas[-1:]}")
    # every step of an episode holds the command of its start
    bounds = starts + [len(commands)]
    for lo, hi in zip(bounds, bounds[1:]):
        assert torch.equal(commands[lo:hi], commands[lo].expand(hi - lo, 7))


def test_command_schedule_takes_the_next_command_at_each_start_and_then_repeats_the_last():
    from tensordict import TensorDict

    actions = actions_for([2, 17], [80.0, 100.0])
    policy = CommandSchedule(actions)

    def step(*is_init):
        td = TensorDict({"is_init": torch.tensor(is_init).reshape(-1, 1)}, batch_size=[len(is_init)])
        return policy(td)["action"]

    # one environment: starts take commands 0, 1, then 1 again; other steps hold the current one
    assert torch.equal(step(True), actions[:1])
    assert torch.equal(step(False), actions[:1])
    assert torch.equal(step(True), actions[1:2])
    assert torch.equal(step(True), actions[1:2])
    assert policy.next_index == 3
    # a batch of two environments: each takes the next command when it starts, in order
    three = actions_for([2, 17, 8], [80.0, 100.0, 70.0])
    policy = CommandSchedule(three)
    assert torch.equal(step(True, True), three[[0, 1]])
    assert torch.equal(step(False, True), three[[0, 2]])
    assert torch.equal(step(True, False), three[[2, 2]])


def _assert_same_push(ref, out) -> None:
    assert set(ref.keys(True, True)) == set(out.keys(True, True)) and ref.batch_size == out.batch_size
    for key in ref.keys(True, True):
        a, b = ref.get(key), out.get(key)
        assert a.dtype == b.dtype and torch.equal(a, b), key


@pytest.fixture(scope="module")
def whole_push_env():
    env = make_push_env(level="push")
    yield env
    env.close()


def test_whole_push_env_specs_and_episode(whole_push_env):
    check_env_specs(whole_push_env)
    td = whole_push_env.rollout(5, HoldCommand(command_to_action(5, 90.0)))
    assert td.batch_size == (1,)  # one step is the whole push, which ends the episode
    assert bool(td["is_init"][0]) and not bool(td["next", "is_init"][0])
    assert bool(td["next", "terminated"][0]) and not bool(td["next", "truncated"][0])
    assert td["next", "push"].batch_size == (1, EPISODE_STEPS)
    assert classify_outcome(td["next", "push"][0]) == "slide"


def test_whole_push_env_gives_the_per_step_envs_trajectory_bit_for_bit(whole_push_env, push_env):
    for position, theta in [(17, 90.0), (5, 90.0), (9, 63.25)]:
        action = command_to_action(position, theta)
        ref = push_env.rollout(EPISODE_STEPS, HoldCommand(action))
        _assert_same_push(ref, whole_push_env.rollout(1, HoldCommand(action))["next", "push"][0])


def test_whole_push_env_draws_the_distractor_perturbations_as_the_per_step_env():
    actions = actions_for([1, 16, 5, 1], [90.0, 110.0, 95.0, 90.0])
    step_env = make_push_env(seed=7, scenario="distractor")
    env = make_push_env(seed=7, scenario="distractor", level="push")
    outs = [env.rollout(1, HoldCommand(a))["next", "push"][0] for a in actions]
    env.close()
    refs = [step_env.rollout(EPISODE_STEPS, HoldCommand(a)) for a in actions]
    for ref, out in zip(refs, outs):
        _assert_same_push(ref, out)
    assert not torch.equal(outs[0]["next", "polyflap_pose"], outs[3]["next", "polyflap_pose"])  # the same command, drawn anew


def test_collector_and_curiosity_policy_drive_the_whole_push_env_as_the_per_step_env():
    from torchrl.collectors import Collector

    from curio.envs import PushCommandSpace, collect_pushes
    from curio.intrinsic import CuriosityPolicy, LearnerOptions, RegionLearner
    from curio.world_models import make_world_model

    prior = collect_pushes([5, 17], [90.0, 90.0], num_workers=1, progress=False)
    pushes = {}
    for level, frames in (("step", EPISODE_STEPS), ("push", 1)):
        model = make_world_model(generator=torch.Generator().manual_seed(0))
        model.fit_normalization(prior)
        learner = RegionLearner(model, PushCommandSpace(), LearnerOptions(kappa=2, updates_per_push=1, batch_size=2), seed=0)
        collector = Collector(make_push_env(level=level), CuriosityPolicy(learner), frames_per_batch=frames,
                              total_frames=3 * frames)
        pushes[level] = []
        for batch in collector:
            push = batch["next", "push"][0] if level == "push" else batch.reshape(-1).exclude("collector")
            learner.observe(push)
            pushes[level].append(push)
        collector.shutdown()
    assert len(pushes["push"]) == 3
    assert len({tuple(p["action"][0].tolist()) for p in pushes["push"]}) == 3  # a new command each push
    for ref, out in zip(pushes["step"], pushes["push"]):
        _assert_same_push(ref, out)


def test_make_push_env_refuses_an_unknown_level():
    with pytest.raises(ValueError, match="level must be 'step' or 'push', got 'episode'"):
        make_push_env(level="episode")


@pytest.mark.slow
def test_a_parallel_env_of_whole_push_envs_gives_each_workers_push_bit_for_bit(whole_push_env):
    import functools

    actions = actions_for([2, 17], [90.0, 90.0])
    penv = ParallelEnv(2, functools.partial(make_push_env, level="push"))
    try:
        td = penv.rollout(1, HoldCommand(actions))
    finally:
        penv.close()
    assert td["next", "push"].batch_size == (2, 1, EPISODE_STEPS)
    for k, a in enumerate(actions):
        _assert_same_push(whole_push_env.rollout(1, HoldCommand(a))["next", "push"][0], td["next", "push"][k, 0])


def test_the_whole_push_env_says_what_it_holds_as_the_per_step_env_does():
    from curio.envs import Polyflap

    flap = Polyflap(outline=((-0.1, -0.06), (0.1, -0.06), (0.1, 0.0), (0.05, 0.0), (0.05, 0.06), (-0.1, 0.06)))
    per_step, whole = make_push_env(polyflap=flap), make_push_env(polyflap=flap, level="push")
    assert whole.scene == per_step.scene and whole.polyflap == flap
    assert make_push_env(level="push").polyflap == make_push_env().polyflap
