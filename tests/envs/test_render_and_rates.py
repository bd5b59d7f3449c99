"""Offscreen pictures of a push, and the affordance rates of random pushes."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from curio.envs import collect_dataset, classify_outcomes, render_push, save_frames


def test_render_push_writes_a_strip_and_a_gif(tmp_path):
    frames = render_push(17, 90.0, tmp_path / "flip.png", frames=3, width=80, height=60)
    assert frames.shape == (3, 60, 80, 3) and frames.dtype == np.uint8
    assert frames[0].std() > 5  # a picture, not a blank frame
    assert not np.array_equal(frames[0], frames[-1])  # the polyflap moved
    strip = Image.open(tmp_path / "flip.png")
    assert strip.size == (3 * 80 + 2 * 4, 60)
    render_push(2, 90.0, tmp_path / "slide.gif", frames=2, width=40, height=30)
    gif = Image.open(tmp_path / "slide.gif")
    assert gif.n_frames == 2
    with pytest.raises(ValueError, match=r"\.png, \.gif or \.mp4"):
        render_push(2, 90.0, tmp_path / "x.jpg", frames=2, width=40, height=30)
    with pytest.raises(ValueError, match="frames"):
        render_push(2, 90.0, frames=1)


def _frames() -> np.ndarray:
    """Three 6x5 frames of flat colours (exact in a GIF's palette), each with one black pixel of its own."""
    frames = np.zeros((3, 6, 5, 3), np.uint8)
    for k, colour in enumerate([(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
        frames[k] = colour
        frames[k, k, k] = 0
    return frames


def test_save_frames_writes_a_strip_and_a_gif_of_exactly_the_frames(tmp_path):
    frames = _frames()
    png = save_frames(frames, tmp_path / "strip.png")
    assert png == tmp_path / "strip.png"
    strip = np.asarray(Image.open(png).convert("RGB"))
    assert strip.shape == (6, 3 * 5 + 2 * 4, 3)  # the frames side by side, 4 white columns between them
    for k in range(3):
        assert np.array_equal(strip[:, k * 9: k * 9 + 5], frames[k])
    assert (strip[:, 5:9] == 255).all() and (strip[:, 14:18] == 255).all()
    gif = Image.open(save_frames(frames, tmp_path / "anim.gif", frame_ms=50))
    assert gif.n_frames == 3 and gif.info["duration"] == 50
    for k in range(3):
        gif.seek(k)
        assert np.array_equal(np.asarray(gif.convert("RGB")), frames[k])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["anim.gif", "strip.png"]  # nothing half-written beside them


@pytest.mark.parametrize(
    "frames",
    [
        _frames().astype(np.float32),  # not uint8
        _frames().astype(np.uint16),
        _frames()[0],  # one frame without the F axis
        np.zeros((2, 6, 5, 4), np.uint8),  # RGBA
        np.zeros((0, 6, 5, 3), np.uint8),  # no frame
    ],
)
def test_save_frames_refuses_frames_that_are_not_uint8_rgb(tmp_path, frames):
    with pytest.raises(ValueError, match=r"frames must be uint8 \[F, H, W, 3\] with F >= 1"):
        save_frames(frames, tmp_path / "x.png")
    assert not list(tmp_path.iterdir())


def test_save_frames_refuses_other_file_types(tmp_path):
    with pytest.raises(ValueError, match=r"out must end in \.png, \.gif or \.mp4, got '.*x.jpg'"):
        save_frames(_frames(), tmp_path / "x.jpg")
    assert not list(tmp_path.iterdir())


def test_a_gif_animates_the_whole_push_in_a_few_hundred_kilobytes(tmp_path):
    frames = render_push(17, 90.0, tmp_path / "flip.gif", width=96, height=72)
    assert frames.shape == (31, 72, 96, 3)  # every third control step of the 91, by default for an animation
    gif = Image.open(tmp_path / "flip.gif")
    assert gif.n_frames == 31 and gif.size == (96, 72) and gif.info["loop"] == 0
    assert (tmp_path / "flip.gif").stat().st_size < 100_000  # one shared palette: the push's frames differ little
    moved = sum(not np.array_equal(frames[k], frames[k + 1]) for k in range(30))
    assert moved >= 20  # an animation of the push, not of a still scene
    gif.seek(30)
    last = np.asarray(gif.convert("RGB")).astype(int)
    assert np.abs(last - frames[-1]).mean() < 8  # the GIF's last frame is the push's end, up to its palette


def test_save_frames_refuses_a_frame_time_it_cannot_show(tmp_path):
    with pytest.raises(ValueError, match=r"frame_ms must be an int >= 10"):
        save_frames(_frames(), tmp_path / "x.gif", frame_ms=0)
    assert not list(tmp_path.iterdir())


def test_an_mp4_needs_the_video_extra_or_is_written(tmp_path):
    import importlib.util

    if importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.raises(ImportError, match=r"imageio-ffmpeg.*curio\[video\]"):
            save_frames(_frames(), tmp_path / "x.mp4")
        with pytest.raises(ImportError, match=r"imageio-ffmpeg.*curio\[video\]"):
            render_push(17, 90.0, tmp_path / "x.mp4")  # refused before the push is simulated
        assert not list(tmp_path.iterdir())
    else:
        path = save_frames(np.zeros((4, 16, 16, 3), np.uint8), tmp_path / "x.mp4")
        assert path.stat().st_size > 0


@pytest.fixture(scope="module")
def flip_poses():
    """The polyflap's observed poses [91, 6] of the flip (position 17, theta 90)."""
    from curio.envs import HoldCommand, command_to_action, make_push_env

    push = make_push_env().rollout(91, HoldCommand(command_to_action(17, 90.0)))
    return push["next", "polyflap_pose"].numpy()


def test_a_ghost_is_drawn_where_its_poses_put_it(flip_poses):
    plain = render_push(17, 90.0, frames=2, width=160, height=120).astype(int)
    shifted = flip_poses.copy()
    shifted[:, 0] += 0.08  # 8 cm further along x than the simulated polyflap
    ghost = render_push(17, 90.0, frames=2, width=160, height=120, ghost=shifted, ghost_rgba=(0.0, 0.0, 1.0, 0.5)).astype(int)
    changed = np.abs(ghost - plain).sum(-1) > 30
    assert changed[0].sum() > 100 and changed[1].sum() > 100  # a translucent polyflap in every frame
    assert changed.mean() < 0.2  # and only there: the arm, the table and the real polyflap are as simulated
    bluer = (ghost[..., 2] - ghost[..., 0]) - (plain[..., 2] - plain[..., 0])
    assert bluer[changed].mean() > 40  # the ghost's colour shows through where it is
    again = render_push(17, 90.0, frames=2, width=160, height=120).astype(int)
    assert np.array_equal(again, plain)  # the ghost renders in its own copy of the scene: the push is unchanged


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"ghost": np.zeros((90, 6))}, r"ghost must be finite polyflap poses \[91, 6\]"),
        ({"ghost": np.full((91, 6), np.nan)}, r"ghost must be finite polyflap poses \[91, 6\]"),
        ({"ghost": "poses"}, r"ghost must be .*polyflap poses \[91, 6\]"),
        ({"ghost": np.zeros((91, 6)), "ghost_rgba": (0, 0, 1)}, r"ghost_rgba must be four numbers in \[0, 1\]"),
        ({"ghost": np.zeros((91, 6)), "ghost_rgba": (0, 0, 2, 0.5)}, r"ghost_rgba must be four numbers in \[0, 1\]"),
        ({"frames": 2.5}, r"frames must be an integer >= 2"),
    ],
)
def test_render_push_refuses_a_bad_ghost_or_frame_count(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        render_push(17, 90.0, tmp_path / "x.gif", width=40, height=30, **kwargs)
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_random_pushes_show_both_affordances():
    data = collect_dataset(200, seed=11, progress=False)
    labels = classify_outcomes(data)
    for outcome in ("slide", "flip"):
        assert labels.count(outcome) / len(labels) >= 0.15, outcome
