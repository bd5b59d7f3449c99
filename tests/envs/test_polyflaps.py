"""Polyflaps of any outline: geometry, refusals, MuJoCo bodies, families, pushes and labels on every shape."""

from __future__ import annotations

import json
import math
import re

import mujoco
import numpy as np
import pytest

from curio.envs import (
    FAMILIES,
    HoldCommand,
    Polyflap,
    PolyflapSpec,
    PushCommandSpace,
    SceneSpec,
    build_mjcf,
    classify_outcome,
    make_push_env,
    sample_polyflaps,
    start_position_xyz,
)
from curio.envs._polyflaps import _area2, _convex_pieces, _is_convex

RECT = ((-0.1, -0.05), (0.1, -0.05), (0.1, 0.05), (-0.1, 0.05))  # the default polyflap's sheet, flat
L_SHAPE = ((-0.1, -0.06), (0.1, -0.06), (0.1, 0.0), (0.05, 0.0), (0.05, 0.06), (-0.1, 0.06))


def _model(polyflap) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(build_mjcf(SceneSpec(polyflap=polyflap)))


def _polyflap_geoms(model: mujoco.MjModel) -> list[int]:
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "polyflap")
    return [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]


def test_the_default_start_positions_are_todays_exactly():
    """Centre of the standing flap +-0.05 m along its normal, +-0.06 m along the fold, 0.017 / centre / 0.08 m high."""
    pf = PolyflapSpec()
    centre = np.asarray(pf.position) + np.asarray(pf.standing_centre_local)
    for p in range(1, 19):
        i = p - 1
        want = centre + np.array([-0.05 if i < 9 else 0.05, (0.06, 0.0, -0.06)[i % 3], 0.0])
        want[2] = (0.017, centre[2], 0.08)[(i % 9) // 3]
        assert np.array_equal(start_position_xyz(p), want), p


def test_a_rectangle_outline_is_the_default_polyflap_as_meshes():
    general, boxes = Polyflap(outline=RECT), PolyflapSpec()
    np.testing.assert_allclose(general.standing_centre_local, boxes.standing_centre_local, atol=1e-12)
    for p in (1, 9, 14, 18):
        np.testing.assert_allclose(start_position_xyz(p, general), start_position_xyz(p), atol=1e-12)
    a, b = _model(general), _model(boxes)
    ba, bb = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "polyflap") for m in (a, b))
    assert a.body_mass[ba] == pytest.approx(0.05, rel=1e-6) and b.body_mass[bb] == pytest.approx(0.05, rel=1e-6)
    np.testing.assert_allclose(a.body_ipos[ba], b.body_ipos[bb], atol=1e-9)
    np.testing.assert_allclose(np.sort(a.body_inertia[ba]), np.sort(b.body_inertia[bb]), rtol=1e-4)
    assert [mujoco.mj_id2name(a, mujoco.mjtObj.mjOBJ_GEOM, g) for g in _polyflap_geoms(a)] == ["lying_flap", "standing_flap"]


def test_any_fold_line_is_measured_from_the_chord_through_the_outline():
    # a fold at 45 degrees through (0.02, 0): the body origin is the middle of its chord, the pieces on either side
    pf = Polyflap(outline=RECT, fold_point=(0.02, 0.0), fold_direction_deg=45.0)
    lying, standing = pf.pieces_local
    assert min(x for x, _ in lying) == pytest.approx(0.0, abs=1e-12) and max(x for x, _ in standing) == pytest.approx(0.0, abs=1e-12)
    assert (abs(_area2(lying)) + abs(_area2(standing))) / 2 == pytest.approx(0.02)  # the sheet's 0.2 x 0.1 m
    chord = [y for x, y in lying if abs(x) < 1e-12]
    assert min(chord) == pytest.approx(-max(chord)) and max(chord) == pytest.approx(0.05 * math.sqrt(2))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"outline": ((0, 0), (0.1, 0.1), (0.1, 0), (0, 0.1))}, "edges cross"),  # a bow tie
    ({"outline": ((-0.1, 0), (0.0, 0), (0.1, 0))}, "at least"),  # no area
    ({"outline": ((0, 0), (0.1, 0), (0.1, 0))}, "repeat a vertex"),
    ({"outline": ((0, 0), (0.1, 0))}, "3 or more vertices"),
    ({"outline": ((0, 0), (0.1, float("nan")), (0, 0.1))}, r"outline\[1\] must be a point"),
    ({"outline": RECT, "fold_point": (0.5, 0.0)}, "exactly two pieces, got 1"),
    # a U whose fold crosses both arms: three pieces
    ({"outline": ((-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (0.05, 0.1), (0.05, -0.05), (-0.05, -0.05), (-0.05, 0.1),
                  (-0.1, 0.1)), "fold_point": (0.0, 0.0), "fold_direction_deg": 0.0}, "exactly two pieces, got 2"),
    ({"outline": RECT, "fold_point": (0.095, 0.0)}, "lying piece is too thin"),
    ({"outline": RECT, "fold_angle_deg": 170.0}, "fold_angle_deg must lie in"),
    ({"outline": RECT, "mass": 0.0}, "mass must be"),
    ({"outline": RECT, "friction": 3.0}, "friction must lie in"),
    ({"outline": RECT, "thickness": 0.01}, "thickness must be under"),
    ({"outline": RECT, "position": (0.2, 0.2)}, "position must be 3"),
])
def test_degenerate_outlines_and_folds_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Polyflap(**kwargs)


def test_an_outline_may_be_an_array_and_is_kept_as_tuples():
    pf = Polyflap(outline=np.array(L_SHAPE), fold_point=np.array([0.0, 0.0]).tolist())
    assert pf == Polyflap(outline=L_SHAPE) and isinstance(pf.outline[0], tuple)
    with pytest.raises(ValueError, match="3 or more vertices"):
        Polyflap(outline=np.zeros((2, 2)))


def test_a_concave_piece_is_split_into_convex_parts_of_its_area():
    pf = Polyflap(outline=L_SHAPE)
    lying = list(pf.pieces_local[0])
    assert not _is_convex(lying)
    parts = _convex_pieces(lying)
    assert len(parts) == 2 and all(_is_convex(p) for p in parts)
    assert sum(abs(_area2(p)) for p in parts) == pytest.approx(abs(_area2(lying)), rel=1e-12)
    model = _model(pf)
    geoms = _polyflap_geoms(model)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in geoms]
    assert names == ["lying_flap", "lying_flap_1", "standing_flap"]
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "polyflap")
    assert model.body_mass[body] == pytest.approx(0.05, rel=1e-5)
    # mass by area: the lying piece is 0.1 x 0.12 m less a 0.05 x 0.06 m notch, the standing one 0.1 x 0.12 m
    assert abs(_area2(lying)) / 2 == pytest.approx(0.012 - 0.003)
    masses = [float(m) for m in re.findall(r'mass="([^"]+)"', pf.mjcf()[1])]
    assert sum(masses[:2]) == pytest.approx(0.05 * 0.009 / 0.021, rel=1e-5)
    assert masses[2] == pytest.approx(0.05 * 0.012 / 0.021, rel=1e-5)


def test_sample_polyflaps_is_seeded_by_the_seed_and_the_family():
    a = sample_polyflaps(3, family="trapezoids", seed=4)
    assert a == sample_polyflaps(3, family="trapezoids", seed=4)
    assert a != sample_polyflaps(3, family="trapezoids", seed=5)
    assert [p.outline for p in sample_polyflaps(3, family="rectangles", seed=4)] != [p.outline for p in a]
    assert sample_polyflaps(5, family="trapezoids", seed=4)[:3] == a  # more members extend, not reshuffle
    for family in FAMILIES:
        members = sample_polyflaps(4, family=family, seed=0, mass=0.08, fold_angle_deg=(80.0, 100.0))
        assert all(p.mass == 0.08 and 80.0 <= p.fold_angle_deg <= 100.0 for p in members)
    for kwargs, match in (({"family": "circles"}, "family must be one of"), ({"seed": -1}, "seed must be"),
                          ({"fold_angle_deg": (10.0, 90.0)}, "fold_angle_deg must be"), ({"colour": 1}, "fields must be")):
        with pytest.raises(ValueError, match=match):
            sample_polyflaps(2, **kwargs)
    with pytest.raises(ValueError, match="n must be"):
        sample_polyflaps(0)


def test_a_scene_of_any_polyflap_round_trips_through_json():
    scene = SceneSpec(polyflap=Polyflap(outline=L_SHAPE, fold_direction_deg=95.0, fold_angle_deg=80.0))
    assert SceneSpec.from_dict(json.loads(json.dumps(scene.to_dict()))) == scene
    bad = json.loads(json.dumps(scene.to_dict()))
    bad["polyflap"]["outline"] = [[0, 0], [0.1, 0.1], [0.1, 0], [0, 0.1]]
    with pytest.raises(ValueError, match="scene: Polyflap.outline must be a simple polygon"):
        SceneSpec.from_dict(bad)


@pytest.fixture(scope="module")
def family_envs():
    """One member of each family, upright enough for a back-up push to flip it, in an env each."""
    return {family: make_push_env(polyflap=sample_polyflaps(1, family=family, seed=2, fold_angle_deg=(80.0, 95.0))[0])
            for family in FAMILIES}


def _lying_tilt_deg(env) -> float:
    """Tilt of the lying piece's normal (the body's z) from the vertical after the last push, off MuJoCo's xmat."""
    physics = env._env.physics
    b = physics.model.name2id("polyflap", "body")
    return math.degrees(math.acos(max(-1.0, min(1.0, float(physics.data.xmat[b].reshape(3, 3)[2, 2])))))


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_slide_flip_and_none_hold_on_every_family(family_envs, family):
    env = family_envs[family]
    for want, (position, theta) in {"flip": (17, 90.0), "slide": (2, 90.0), "none": (1, 60.0)}.items():
        push = env.rollout(100, HoldCommand(env.command_action(position, theta)))
        travel = float(np.abs(push["next", "polyflap_pose"][-1, :2] - push["next", "polyflap_pose"][0, :2]).max())
        tilt = _lying_tilt_deg(env)
        # what the physics did, read apart from the label: over the fold, across the table, or untouched
        if want == "flip":
            assert tilt > 45.0
        elif want == "slide":
            assert tilt < 10.0 and travel > 0.01
        else:
            assert tilt < 1.0 and travel < 1e-3
        assert classify_outcome(push) == want, (family, position, theta)


def test_the_env_says_what_it_holds_and_the_learner_pushes_its_object(family_envs):
    from curio.experiments import push_region_learner

    big = PolyflapSpec(lying_length=0.13, standing_height=0.13, width=0.13)
    env = make_push_env(start_positions=[2, 17], polyflap=big)
    assert env.polyflap == big and env.scene.polyflap == big
    space = PushCommandSpace.of_env(env)
    assert space.polyflap == big and space.start_positions == (2, 17)
    np.testing.assert_allclose(space.points[1].numpy(), start_position_xyz(17, big))
    assert not np.allclose(space.points[1].numpy(), start_position_xyz(17))
    learner = push_region_learner(env, seed=0)
    assert learner.space.polyflap == big
    record = learner.observe(env.rollout(100, HoldCommand(learner.next_action())))
    assert record["position"] in (2, 17) and math.isfinite(record["error"])
    with pytest.raises(ValueError, match="space must be built for the env's polyflap"):
        push_region_learner(env, seed=0, space=PushCommandSpace([2, 17]))
    tri_env = family_envs["triangles"]
    assert PushCommandSpace.of_env(tri_env).polyflap == tri_env.polyflap


def test_bad_polyflaps_are_refused_where_a_polyflap_is_taken():
    with pytest.raises(ValueError, match="polyflap must be a PolyflapSpec, a Polyflap or None"):
        start_position_xyz(1, "big")
    with pytest.raises(ValueError, match="polyflap must be a PolyflapSpec, a Polyflap or None"):
        PushCommandSpace(polyflap=RECT)
    with pytest.raises(ValueError, match="SceneSpec.polyflap must be a PolyflapSpec or a Polyflap"):
        SceneSpec(polyflap=RECT)
    env = make_push_env(polyflap={"outline": RECT, "fold_angle_deg": 85.0})
    assert isinstance(env.polyflap, Polyflap) and env.polyflap.fold_angle_deg == 85.0


def test_a_scenario_sets_the_friction_of_every_part_of_a_concave_polyflap():
    env = make_push_env(polyflap=Polyflap(outline=L_SHAPE), scenario="distractor", seed=0)
    model = env._env.physics.model
    parts = [model.name2id(n, "geom") for n in ("table", "lying_flap", "lying_flap_1", "standing_flap")]
    seen = set()
    for position in (1, 10):  # positions whose pushes the distractor scenario perturbs
        env.rollout(100, HoldCommand(env.command_action(position, 90.0)))
        friction = model.geom_friction[parts, 0]
        assert np.all(friction == friction[0])
        seen.add(float(friction[0]))
    assert len(seen) == 2 and 0.5 not in seen


def test_render_polyflap_shows_the_object_resting_where_its_outline_says():
    from curio.envs import render_polyflap

    def orange(img: np.ndarray) -> int:  # the polyflap's material is (0.85, 0.55, 0.2)
        r, g, b = (img[..., k].astype(int) for k in range(3))
        return int(((r > g + 30) & (g > b + 30)).sum())

    small = render_polyflap(Polyflap(outline=((-0.04, -0.03), (0.04, -0.03), (0.04, 0.03), (-0.04, 0.03))), width=96, height=72)
    large = render_polyflap(Polyflap(outline=RECT), width=96, height=72)
    assert small.shape == large.shape == (72, 96, 3) and small.dtype == np.uint8
    assert 0 < orange(small) < orange(large)
    for kwargs, match in (({"width": 0}, "width must be"), ({"distance": -1.0}, "distance must be")):
        with pytest.raises(ValueError, match=match):
            render_polyflap(PolyflapSpec(), **kwargs)
    with pytest.raises(ValueError, match="polyflap must be"):
        render_polyflap(RECT)
