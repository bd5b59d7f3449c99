"""Offscreen pictures of a push, and the affordance rates of random pushes."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from curio.envs import collect_dataset, classify_outcomes, render_push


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


@pytest.mark.slow
def test_random_pushes_show_both_affordances():
    data = collect_dataset(200, seed=11, progress=False)
    labels = classify_outcomes(data)
    for outcome in ("slide", "flip"):
        assert labels.count(outcome) / len(labels) >= 0.15, outcome
