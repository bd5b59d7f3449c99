"""Scenarios of the push task: the paper's unchanged, the distractor's sectors behave as documented."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from curio.envs import (
    EPISODE_STEPS,
    HoldCommand,
    PushPerturbation,
    Scenario,
    SceneSpec,
    check_scenario,
    classify_outcome,
    command_to_action,
    make_push_env,
    push_task_of,
)


def _push(env, position: int, theta: float):
    return env.rollout(EPISODE_STEPS, HoldCommand(command_to_action(position, theta)))


def _flap(td) -> torch.Tensor:
    return td.get(("next", "polyflap_pose")).double()


def _assert_same(a, b) -> None:
    for key in (("next", "polyflap_pose"), ("next", "effector_pose"), ("next", "joint_angles")):
        assert torch.equal(a.get(key), b.get(key)), key


@pytest.fixture(scope="module")
def envs():
    return make_push_env(seed=0), make_push_env(scenario="distractor", seed=0)


def test_paper_scenario_is_the_default_bit_for_bit(envs):
    paper, _ = envs
    named = make_push_env(scenario="paper", seed=5)
    explicit = make_push_env(scenario=Scenario.paper())
    for position, theta in ((17, 90.0), (1, 70.0)):
        ref = _push(paper, position, theta)
        _assert_same(ref, _push(named, position, theta))
        _assert_same(ref, _push(explicit, position, theta))
    assert push_task_of(named).perturbation is None


def test_learnable_sector_is_the_paper_push_even_after_perturbed_pushes(envs):
    paper, distractor = envs
    _push(distractor, 4, 80.0)  # unlearnable: friction and start pose changed
    _push(distractor, 6, 80.0)  # trivial: polyflap far away
    for position, theta in ((2, 90.0), (17, 90.0)):
        td = _push(distractor, position, theta)
        assert push_task_of(distractor).perturbation.sector == "learnable"
        _assert_same(_push(paper, position, theta), td)


def test_unlearnable_pushes_differ_for_one_command_learnable_ones_do_not(envs):
    paper, distractor = envs
    finals = {"learnable": [], "unlearnable": []}
    frictions = []
    for _ in range(4):
        finals["unlearnable"].append(_flap(_push(distractor, 10, 90.0))[-1])
        frictions.append(push_task_of(distractor).perturbation.friction)
        finals["learnable"].append(_flap(_push(distractor, 11, 90.0))[-1])
    learn, unlearn = torch.stack(finals["learnable"]), torch.stack(finals["unlearnable"])
    assert torch.equal(learn, learn[:1].expand_as(learn))  # identical command, identical outcome
    spread = torch.linalg.vector_norm(unlearn[:, :2] - unlearn[:, :2].mean(0), dim=-1).max()
    assert spread > 0.005, spread  # final positions several mm apart
    assert len(set(frictions)) == 4 and all(0.1 <= f <= 1.0 for f in frictions)


def test_unlearnable_start_pose_is_turned_and_observed(envs):
    _, distractor = envs
    td = _push(distractor, 1, 90.0)
    pert = push_task_of(distractor).perturbation
    assert pert.sector == "unlearnable" and pert.position == 1
    first = _flap(td)[0] - torch.as_tensor(pert.pose_noise[0]).double()
    # The first observed pose, less its noise, is the perturbed start pose (turned <= 25 degrees, moved <= 8 mm per axis).
    assert torch.allclose(first[:2], torch.as_tensor(pert.polyflap_qpos[:2]), atol=2e-3)
    assert abs(float(first[5])) <= np.radians(25.0) + 1e-3
    assert abs(np.linalg.norm(pert.polyflap_qpos[3:]) - 1.0) < 1e-12


def test_trivial_pushes_move_nothing(envs):
    _, distractor = envs
    for position, theta in ((3, 60.0), (18, 119.0), (9, 90.0)):
        td = _flap(_push(distractor, position, theta))
        assert push_task_of(distractor).perturbation.sector == "trivial"
        assert float((td - td[0]).abs().max()) < 1e-4
        assert td[0, 1] > 0.5  # out of reach
        assert classify_outcome(td) == "none"


def test_same_seed_same_perturbations_other_seed_others():
    def frictions(seed: int) -> list[float]:
        env = make_push_env(scenario="distractor", seed=seed)
        out = []
        for theta in (70.0, 90.0):
            _push(env, 7, theta)
            out.append(push_task_of(env).perturbation.friction)
        return out

    assert frictions(3) == frictions(3)
    assert frictions(3) != frictions(4)


def test_perturb_draws_only_for_unlearnable_and_apply_sets_model():
    import mujoco

    from curio.envs import build_mjcf

    s = Scenario.distractor()
    rest = np.array([0.2, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0])
    rng = np.random.RandomState(0)
    state = rng.get_state()[1].copy()
    s.perturb(2, SceneSpec(), rest, rng)
    s.perturb(3, SceneSpec(), rest, rng)
    assert np.array_equal(rng.get_state()[1], state) and rng.get_state()[2] == np.random.RandomState(0).get_state()[2]
    p = s.perturb(1, SceneSpec(), rest, rng)
    ref = np.random.RandomState(0)
    assert p.friction == ref.uniform(0.1, 1.0)
    model = mujoco.MjModel.from_xml_string(build_mjcf())
    data = mujoco.MjData(model)
    p.apply(model, data)
    table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    assert model.geom_friction[table, 0] == p.friction
    assert np.array_equal(data.qpos[-7:], p.polyflap_qpos)
    with pytest.raises(ValueError, match="model"):
        p.apply("not a model")


def test_observation_noise_is_drawn_for_unlearnable_pushes_only_on_x_y_and_yaw():
    rest = np.array([0.2, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0])
    noisy, clean = Scenario.distractor(), Scenario.distractor(observation_noise=(0.0, 0.0))
    assert noisy.observation_noise == (0.003, 0.03)
    rng_n, rng_c = np.random.RandomState(1), np.random.RandomState(1)
    pn, pc = noisy.perturb(4, SceneSpec(), rest, rng_n), clean.perturb(4, SceneSpec(), rest, rng_c)
    # The same four physical draws first; the noise after them, [91, 3] standard normals.
    assert pn.friction == pc.friction and np.array_equal(pn.polyflap_qpos, pc.polyflap_qpos)
    assert pc.pose_noise is None
    z = np.random.RandomState(1)
    z.uniform(size=4)
    expect = z.standard_normal((EPISODE_STEPS, 3))
    assert pn.pose_noise.shape == (EPISODE_STEPS, 6) and pn.pose_noise.dtype == np.float32
    assert np.array_equal(pn.pose_noise[:, :2], (expect[:, :2] * 0.003).astype(np.float32))
    assert np.array_equal(pn.pose_noise[:, 5], (expect[:, 2] * 0.03).astype(np.float32))
    assert not pn.pose_noise[:, 2:5].any()
    assert np.array_equal(rng_n.get_state()[1], z.get_state()[1])
    for position in (2, 3):  # learnable and trivial pushes observe the physics' poses
        assert noisy.perturb(position, SceneSpec(), rest, rng_n).pose_noise is None


def test_observation_noise_changes_the_observations_not_the_physics():
    noisy = make_push_env(scenario="distractor", seed=11)
    clean = make_push_env(scenario=Scenario.distractor(observation_noise=(0.0, 0.0)), seed=11)
    a, b = _flap(_push(noisy, 7, 100.0)), _flap(_push(clean, 7, 100.0))
    noise = torch.as_tensor(push_task_of(noisy).perturbation.pose_noise).double()
    # The physics is the same push: observed minus noise is the clean observation (float32 rounding apart).
    assert torch.allclose(a - noise, b, atol=1e-6, rtol=0)
    assert torch.equal(a[:, 2:5], b[:, 2:5])  # z, roll and pitch exact
    assert float((a - b)[:, [0, 1]].std()) > 0.002 and float((a - b)[:, 5].std()) > 0.02
    # The simulated state itself is untouched by the noise: the same final state, bit for bit.
    (pn, pc) = (e.base_env._env.physics if hasattr(e, "base_env") else e._env.physics for e in (noisy, clean))
    assert np.array_equal(pn.data.qpos, pc.data.qpos) and np.array_equal(pn.data.qvel, pc.data.qvel)
    # A learnable push right after is noise-free on both.
    _assert_same(_push(noisy, 8, 90.0), _push(clean, 8, 90.0))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"unlearnable_positions": (1, 2), "trivial_positions": (2,)}, "disjoint"),
        ({"unlearnable_positions": (19,)}, "start_positions"),
        ({"friction_range": (0.0, 1.0)}, "friction_range"),
        ({"friction_range": (0.8, 0.2)}, "friction_range"),
        ({"yaw_range_deg": 90.0}, "yaw_range_deg"),
        ({"offset_range": float("nan")}, "offset_range"),
        ({"trivial_shift": (0.0, 0.1)}, "trivial_shift"),
        ({"name": ""}, "name"),
        ({"observation_noise": (0.05, 0.0)}, "observation_noise"),
        ({"observation_noise": (0.0, float("inf"))}, "observation_noise"),
        ({"observation_noise": (0.001,)}, "observation_noise"),
        ({"observation_noise": (True, 0.0)}, "observation_noise"),
    ],
)
def test_bad_scenarios_raise_naming_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Scenario(**kwargs)


def test_bad_arguments_raise_naming_them():
    s = Scenario.distractor()
    rest = np.array([0.2, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0])
    rng = np.random.RandomState(0)
    with pytest.raises(ValueError, match="scenario"):
        check_scenario("noisy")
    with pytest.raises(ValueError, match="scenario"):
        make_push_env(scenario=3)
    with pytest.raises(ValueError, match="position"):
        s.sector(0)
    with pytest.raises(ValueError, match="sector"):
        s.positions("easy")
    with pytest.raises(ValueError, match="rest_qpos"):
        s.perturb(1, SceneSpec(), rest[:3], rng)
    with pytest.raises(ValueError, match="rng"):
        s.perturb(1, SceneSpec(), rest, 0)
    with pytest.raises(ValueError, match="scene"):
        s.perturb(1, SceneSpec(table_friction=0.7), rest, rng)
    assert isinstance(s.perturb(2, SceneSpec(), rest, rng), PushPerturbation)
    assert s.positions("unlearnable") == (1, 4, 7, 10, 13, 16) and s.positions("trivial") == (3, 6, 9, 12, 15, 18)
