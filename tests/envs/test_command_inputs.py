"""The command encoding and the scene specs, as a fuzzer would try them."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from curio.envs import (ArmSpec, CommandSchedule, PolyflapSpec, PushCommandSpace, SceneSpec, action_to_command, actions_for,
                        check_start_positions, command_to_action, make_push_env, start_position_name, start_position_xyz)

subsets = st.lists(st.integers(1, 18), min_size=1, max_size=18, unique=True)


@given(allowed=subsets, data=st.data(), theta=st.floats(60.0, 120.0))
def test_encoding_then_decoding_gives_the_command_back(allowed, data, theta):
    position = data.draw(st.sampled_from(allowed))
    action = command_to_action(position, theta, allowed)
    assert action.shape == (2,) and bool((action.abs() <= 1).all())
    p, t = action_to_command(action, allowed)
    assert p == position and t == pytest.approx(theta, abs=1e-4)


@given(action=st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2), allowed=subsets)
def test_every_action_in_the_box_decodes_to_an_allowed_command(action, allowed):
    p, t = action_to_command(torch.tensor(action), allowed)
    assert p in allowed and 60.0 <= t <= 120.0


_not_a_number = st.one_of(st.text(max_size=3), st.booleans(), st.none(), st.lists(st.integers(), max_size=2),
                          st.just(float("nan")), st.just(float("inf")), st.floats(120.001, 1e9), st.floats(-1e9, 59.999))


@given(theta=_not_a_number)
def test_a_theta_that_is_not_a_degree_in_range_is_refused(theta):
    with pytest.raises(ValueError, match="theta_deg"):
        command_to_action(1, theta)


@given(position=st.one_of(st.booleans(), st.text(max_size=3), st.integers(19, 1000), st.integers(-1000, 0),
                          st.floats(1.1, 17.9).filter(lambda x: not x.is_integer()), st.none()))
def test_a_position_that_is_not_an_int_in_1_18_is_refused(position):
    for call in (lambda: command_to_action(position, 90.0), lambda: start_position_xyz(position),
                 lambda: start_position_name(position)):
        with pytest.raises(ValueError, match="position"):
            call()


@pytest.mark.parametrize("bad", ["12", b"12", 5, [True, 2], [1, 1], [], [1.5], ["1"], [0], [19], {1: 2}.values() and [None]])
def test_start_position_sets_are_refused_unless_ints_in_1_18(bad):
    with pytest.raises(ValueError, match="start_positions"):
        check_start_positions(bad)


def test_start_position_sets_from_arrays_and_tensors_are_accepted():
    assert check_start_positions(np.array([3, 1])) == (1, 3) == check_start_positions(torch.tensor([1, 3]))


@pytest.mark.parametrize("bad", [["1", "0"], [True, False], torch.tensor([True, False]), [0.0], [0.0, 0.0, 0.0],
                                 [float("nan"), 0.0], [2.0, 0.0], "12"])
def test_actions_that_are_not_two_numbers_in_the_box_are_refused(bad):
    with pytest.raises(ValueError, match="action"):
        action_to_command(bad)


@pytest.mark.parametrize("cls, kwargs, field", [
    (PolyflapSpec, {"fold_angle_deg": "90"}, "fold_angle_deg"), (PolyflapSpec, {"fold_angle_deg": math.nan}, "fold_angle_deg"),
    (PolyflapSpec, {"yaw_deg": math.inf}, "yaw_deg"), (PolyflapSpec, {"mass": True}, "mass"),
    (PolyflapSpec, {"position": (0.2, 0.2)}, "position"), (PolyflapSpec, {"position": "abc"}, "position"),
    (PolyflapSpec, {"friction": 0}, "friction"), (ArmSpec, {"upper_arm": -0.1}, "upper_arm"),
    (ArmSpec, {"kp": math.nan}, "kp"), (ArmSpec, {"joint_ranges_deg": ((1.0, 0.0),) * 6}, "joint_ranges_deg"),
    (ArmSpec, {"joint_ranges_deg": ((0.0, 1.0),)}, "joint_ranges_deg"), (ArmSpec, {"fingertip_radius": 0.2}, "fingertip_radius"),
    (SceneSpec, {"physics_timestep": 0}, "physics_timestep"), (SceneSpec, {"physics_timestep": "x"}, "physics_timestep"),
    (SceneSpec, {"physics_timestep": 0.007}, "physics_timestep"), (SceneSpec, {"table_friction": "0.5"}, "table_friction"),
    (SceneSpec, {"polyflap": {"mass": 1}}, "polyflap"), (SceneSpec, {"arm": None}, "arm"),
])
def test_scene_specs_check_every_field_at_the_boundary(cls, kwargs, field):
    with pytest.raises(ValueError, match=field):
        cls(**kwargs)


def test_scene_from_dict_names_missing_and_unknown_fields():
    d = SceneSpec().to_dict()
    assert SceneSpec.from_dict(d) == SceneSpec()
    del d["polyflap"]["mass"]
    d["arm"]["wings"] = 2
    with pytest.raises(ValueError, match="mass"):
        SceneSpec.from_dict(d)
    with pytest.raises(ValueError, match="scene"):
        SceneSpec.from_dict("not a dict")


def test_an_env_encodes_its_own_start_positions_and_refuses_others():
    """The action's first entry is an index among the env's positions: command_action encodes for the env."""
    env = make_push_env(start_positions=[1, 2, 3])
    assert env.start_positions == (1, 2, 3)
    assert torch.equal(env.command_action(2, 90.0), command_to_action(2, 90.0, [1, 2, 3]))
    assert action_to_command(env.command_action(3, 75.0), env.start_positions) == (3, 75.0)
    # the same action means another position here than in an env of all 18: the default encoding is not this env's
    assert action_to_command(command_to_action(2, 90.0), env.start_positions) == (1, 90.0)
    with pytest.raises(ValueError, match=r"position must be one of the allowed start positions \[1, 2, 3\]"):
        env.command_action(17, 90.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"seed": -1}, r"seed must be None or an int in \[0, 2\*\*32\)"), ({"seed": 2**32}, "seed"),
    ({"seed": 1.5}, "seed"), ({"seed": True}, "seed"), ({"scene": "x"}, "scene must be None or a SceneSpec"),
])
def test_make_push_env_refuses_a_bad_seed_or_scene(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_push_env(**kwargs)


def test_lists_of_commands_must_match_and_a_schedule_must_hold_one():
    assert actions_for([1, 2], [90.0, 80.0]).shape == (2, 2)
    with pytest.raises(ValueError, match="positions and thetas_deg must be non-empty and of one length, got 3 and 1"):
        actions_for([1, 2, 3], [90.0])
    with pytest.raises(ValueError, match="positions and thetas_deg"):
        actions_for([], [])
    with pytest.raises(ValueError, match=r"actions must have shape \[n, 2\] with n >= 1"):
        CommandSchedule(torch.zeros(0, 2))


@pytest.mark.parametrize("bad, match", [
    (torch.zeros(4), r"shape \[n, 4\]"), (torch.zeros(2, 3), r"shape \[n, 4\]"),
    (torch.full((1, 4), math.nan), "finite"), (torch.zeros(1, 4, dtype=torch.bool), "real tensor"),
    ([[0.0] * 4], "real tensor"),
])
def test_start_indices_refuses_what_is_no_batch_of_commands(bad, match):
    with pytest.raises(ValueError, match=match):
        PushCommandSpace().start_indices(bad)


def test_start_indices_finds_each_commands_own_start_point():
    space = PushCommandSpace([4, 9, 17])
    commands = torch.stack([space.encode(p, 70.0) for p in (17, 4, 9, 9)])
    assert space.start_indices(commands).tolist() == [2, 0, 1, 1]


def test_a_perturbed_scenario_refuses_unequal_frictions_when_the_env_is_made():
    scene = SceneSpec(table_friction=0.4)  # the polyflap keeps its own coefficient
    assert scene.table_friction != scene.polyflap.friction
    with pytest.raises(ValueError, match="scene must have equal table and polyflap friction in a perturbed scenario"):
        make_push_env(scene=scene, scenario="distractor", seed=0)
    assert make_push_env(scene=scene).start_positions == tuple(range(1, 19))  # the paper's scenario draws nothing
