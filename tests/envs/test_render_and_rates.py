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
    with pytest.raises(ValueError, match="png or .gif"):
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
    gif = Image.open(save_frames(frames, tmp_path / "anim.gif", gif_ms=50))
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
    with pytest.raises(ValueError, match=r"out must end in .png or .gif, got '.*x.jpg'"):
        save_frames(_frames(), tmp_path / "x.jpg")
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_random_pushes_show_both_affordances():
    data = collect_dataset(200, seed=11, progress=False)
    labels = classify_outcomes(data)
    for outcome in ("slide", "flip"):
        assert labels.count(outcome) / len(labels) >= 0.15, outcome
