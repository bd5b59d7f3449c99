"""Bad inputs to Scenario and PushPerturbation: a ValueError naming the argument, never a silently wrong number."""

from __future__ import annotations

import math

import numpy as np
import pytest

from curio.envs import PushPerturbation, Scenario, SceneSpec

REST = np.array([0.2, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0])


def _perturbation(**overrides) -> PushPerturbation:
    fields = {"position": 1, "sector": "learnable", "polyflap_qpos": REST.copy(), "friction": 0.5, "pose_noise": None}
    return PushPerturbation(**{**fields, **overrides})


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"position": 99}, r"PushPerturbation\.position must be a start position in 1\.\.18, got 99"),
        ({"position": 0}, r"PushPerturbation\.position"),
        ({"position": True}, r"PushPerturbation\.position"),
        ({"position": 2.5}, r"PushPerturbation\.position"),
        ({"position": "3"}, r"PushPerturbation\.position"),
        ({"sector": "banana"}, r"PushPerturbation\.sector must be one of \['learnable', 'unlearnable', 'trivial'\]"),
        ({"sector": None}, r"PushPerturbation\.sector"),
        ({"friction": float("nan")}, r"PushPerturbation\.friction must be a finite number > 0, got nan"),
        ({"friction": -5.0}, r"PushPerturbation\.friction must be a finite number > 0"),
        ({"friction": 0.0}, r"PushPerturbation\.friction"),
        ({"friction": float("inf")}, r"PushPerturbation\.friction"),
        ({"friction": None}, r"PushPerturbation\.friction"),
        ({"friction": "0.5"}, r"PushPerturbation\.friction"),
        ({"friction": True}, r"PushPerturbation\.friction"),
        ({"polyflap_qpos": np.zeros(3)}, r"PushPerturbation\.polyflap_qpos must be 7 finite numbers.*shape \(3,\)"),
        ({"polyflap_qpos": np.full(7, np.nan)}, r"PushPerturbation\.polyflap_qpos must be 7 finite numbers"),
        ({"polyflap_qpos": np.zeros(7)}, r"PushPerturbation\.polyflap_qpos's quaternion .* unit norm"),
        ({"polyflap_qpos": np.array([0.2, 0.2, 0.0, 2.0, 0.0, 0.0, 0.0])},
         r"PushPerturbation\.polyflap_qpos's quaternion"),
        ({"polyflap_qpos": ["a"] * 7}, r"PushPerturbation\.polyflap_qpos must be 7 finite numbers"),
        ({"pose_noise": np.zeros((2, 2), np.float32)}, r"PushPerturbation\.pose_noise must be None or a float32 array "
                                                       r"of shape \(91, 6\), got float32 array of shape \(2, 2\)"),
        ({"pose_noise": np.zeros((91, 6))}, r"PushPerturbation\.pose_noise.*got float64"),
        ({"pose_noise": [[0.0] * 6] * 91}, r"PushPerturbation\.pose_noise.*got list"),
        ({"pose_noise": np.full((91, 6), np.nan, np.float32)}, r"PushPerturbation\.pose_noise must be finite"),
    ],
)
def test_bad_perturbation_fields_raise_naming_the_field(overrides, match):
    with pytest.raises(ValueError, match=match):
        _perturbation(**overrides)


def test_good_perturbations_are_kept_as_given():
    qpos = REST.copy()
    p = _perturbation(position=np.int64(18), sector="trivial", polyflap_qpos=qpos, friction=np.float32(0.3),
                      pose_noise=np.zeros((91, 6), np.float32))
    assert p.polyflap_qpos is qpos and p.position == 18 and p.friction == np.float32(0.3)
    half = math.sqrt(0.5)
    _perturbation(polyflap_qpos=[0.0, 0.0, 0.0, half, 0.0, 0.0, half])  # a unit quaternion, from a list


@pytest.mark.parametrize("step", [-1, 91, 200, 2.0, True, "0", None])
def test_observe_refuses_a_step_outside_the_push(step):
    p = Scenario.distractor().perturb(1, SceneSpec(), REST, np.random.RandomState(0))
    assert p.pose_noise is not None
    with pytest.raises(ValueError, match=r"step must be an int in 0\.\.90"):
        p.observe(step, np.zeros(6))
    with pytest.raises(ValueError, match=r"step must be an int in 0\.\.90"):  # also without noise
        _perturbation().observe(step, np.zeros(6))


def test_observe_refuses_a_pose_of_the_wrong_shape():
    p = Scenario.distractor().perturb(1, SceneSpec(), REST, np.random.RandomState(0))
    for pose in (np.zeros(3), np.zeros((1, 6))):
        with pytest.raises(ValueError, match=r"pose must be a polyflap pose of shape \(6,\)"):
            p.observe(0, pose)
    pose = np.arange(6.0)
    assert np.array_equal(p.observe(0, pose), pose.astype(np.float32) + p.pose_noise[0])
    assert np.array_equal(p.observe(np.int64(90), pose), pose.astype(np.float32) + p.pose_noise[90])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"unlearnable_positions": 5}, r"Scenario\.unlearnable_positions must be a sequence of start positions"),
        ({"unlearnable_positions": None}, r"Scenario\.unlearnable_positions must be a sequence"),
        ({"unlearnable_positions": "14"}, r"Scenario\.unlearnable_positions must be a sequence"),
        ({"unlearnable_positions": (1, 1, 4)}, r"Scenario\.unlearnable_positions: start_positions must not repeat"),
        ({"unlearnable_positions": (0.5,)}, r"Scenario\.unlearnable_positions: start_positions must be integers"),
        ({"trivial_positions": 3}, r"Scenario\.trivial_positions must be a sequence"),
        ({"trivial_positions": (19,)}, r"Scenario\.trivial_positions: start_positions"),
        ({"friction_range": ("a", "b")}, r"Scenario\.friction_range must be a pair of numbers"),
        ({"friction_range": ("0.1", "1.0")}, r"Scenario\.friction_range must be a pair of numbers"),
        ({"friction_range": (True, 1.0)}, r"Scenario\.friction_range must be a pair of numbers"),
        ({"friction_range": "ab"}, r"Scenario\.friction_range must be a pair"),
        ({"friction_range": {0.1, 1.0}}, r"Scenario\.friction_range must be a pair"),
        ({"friction_range": (0.1, float("nan"))}, r"Scenario\.friction_range must satisfy"),
        ({"trivial_shift": "00"}, r"Scenario\.trivial_shift must be 2 finite numbers"),
        ({"trivial_shift": ("a", "b")}, r"Scenario\.trivial_shift must be 2 finite numbers"),
        ({"trivial_shift": (True, 1.0)}, r"Scenario\.trivial_shift must be 2 finite numbers"),
        ({"trivial_shift": None}, r"Scenario\.trivial_shift must be 2 finite numbers"),
        ({"trivial_shift": (0.0, float("nan"))}, r"Scenario\.trivial_shift must be 2 finite numbers"),
    ],
)
def test_bad_scenario_fields_raise_naming_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Scenario(**kwargs)


def test_good_scenario_fields_are_normalized_as_before():
    s = Scenario(unlearnable_positions=np.array([4, 1]), trivial_positions=[], friction_range=(np.float64(0.2), 1),
                 trivial_shift=(0, np.float32(0.5)))
    assert s.unlearnable_positions == (1, 4) and s.trivial_positions == ()
    assert s.friction_range == (0.2, 1.0) and s.trivial_shift == (0.0, 0.5)
    assert Scenario(unlearnable_positions=(3.0,)).unlearnable_positions == (3,)


@pytest.mark.parametrize("quat", [(0.0, 0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0), (1.0, 0.1, 0.0, 0.0)])
def test_perturb_refuses_a_rest_qpos_without_a_unit_quaternion(quat):
    rest = np.array([0.2, 0.2, 0.0, *quat])
    s = Scenario.distractor()
    for position in (1, 2, 3):  # unlearnable, learnable, trivial
        rng = np.random.RandomState(0)
        with pytest.raises(ValueError, match=r"rest_qpos's quaternion \(entries 3-6\) must have unit norm"):
            s.perturb(position, SceneSpec(), rest, rng)
        assert np.array_equal(rng.uniform(size=3), np.random.RandomState(0).uniform(size=3))  # nothing drawn


def test_perturb_refuses_non_numeric_rest_qpos():
    with pytest.raises(ValueError, match=r"rest_qpos must be 7 finite numbers"):
        Scenario.distractor().perturb(2, SceneSpec(), ["x"] * 7, np.random.RandomState(0))


def test_apply_refuses_a_data_not_of_the_model():
    import mujoco

    from curio.envs import build_mjcf

    model = mujoco.MjModel.from_xml_string(build_mjcf(SceneSpec()))
    other = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody></mujoco>')
    p = _perturbation(friction=0.7)
    before = model.geom_friction.copy()
    with pytest.raises(ValueError, match=r"data must be a mujoco\.MjData or None, got str"):
        p.apply(model, "data")
    with pytest.raises(ValueError, match=r"data must be a mujoco\.MjData of model"):
        p.apply(model, mujoco.MjData(other))
    assert np.array_equal(model.geom_friction, before)  # nothing written on a refusal
    data = mujoco.MjData(model)
    p.apply(model, data)
    assert 0.7 in model.geom_friction[:, 0]
