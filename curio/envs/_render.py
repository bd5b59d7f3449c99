"""Offscreen pictures of a push: a PNG strip of frames or an animated GIF.

Rendering uses MuJoCo's offscreen context through dm_control, whose backend is
chosen from ``MUJOCO_GL`` when dm_control is first imported: on a machine
without a display set ``MUJOCO_GL=egl`` (or ``osmesa``) before importing
``curio.envs`` (the scripts that render do so when it is unset and there is no
display). curio itself changes no environment variable.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image

from curio._checks import is_int
from curio._io import atomic_write
from curio.envs._commands import command_to_action
from curio.envs._scene import SceneSpec
from curio.envs.push import EPISODE_STEPS, load

__all__ = ["render_push", "save_frames"]


def render_push(
    position: int,
    theta_deg: float,
    out: str | os.PathLike | None = None,
    *,
    frames: int = 6,
    camera: str = "side",
    width: int = 320,
    height: int = 240,
    scene: SceneSpec | None = None,
) -> np.ndarray:
    """Simulate one push and render ``frames`` evenly spaced pictures of it.

    Args:
        position: start position (1-18).
        theta_deg: direction angle (degrees, [60, 120]).
        out: where to save: ``*.png`` (frames side by side) or ``*.gif``
            (an animation); ``None`` saves nothing.
        frames: number of frames, from the start pose to the push's end (>= 2).
        camera: a camera of the scene, ``"side"`` or ``"overview"``.
        width: frame width in pixels.
        height: frame height in pixels.
        scene: the scene (default: the original's).

    Returns:
        The frames, uint8 [frames, height, width, 3].

    Examples:
        >>> render_push(17, 90.0, frames=2, width=64, height=48).shape
        (2, 48, 64, 3)
    """
    if not isinstance(frames, int) or frames < 2:
        raise ValueError(f"frames must be an integer >= 2, got {frames!r}")
    for name, value, top in (("width", width, 640), ("height", height, 480)):
        if not is_int(value) or not 1 <= value <= top:
            raise ValueError(f"{name} must be an int in 1..{top} (the scene's offscreen buffer), got {value!r}")
    if camera not in ("side", "overview"):
        raise ValueError(f"camera must be 'side' or 'overview', got {camera!r}")
    env = load(scene=scene)
    action = command_to_action(position, theta_deg).numpy()
    env.reset()
    wanted = set(np.linspace(0, EPISODE_STEPS - 1, frames).round().astype(int).tolist())
    images = []
    for k in range(EPISODE_STEPS):
        env.step(action)
        if k in wanted:
            try:
                images.append(env.physics.render(height=height, width=width, camera_id=camera))
            except Exception as e:  # noqa: BLE001  (GLFW/EGL/OSMesa each raise their own errors)
                raise RuntimeError(
                    f"offscreen rendering failed ({type(e).__name__}: {e}); on a machine without a display set "
                    "MUJOCO_GL=egl (or osmesa) before importing curio.envs"
                ) from e
    stack = np.stack(images)
    if out is not None:
        save_frames(stack, out)
    return stack


def save_frames(frames: np.ndarray, out: str | os.PathLike, *, gif_ms: int = 120) -> Path:
    """Save frames [F, H, W, 3] as a PNG strip or a GIF, atomically."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".png", ".gif"):
        raise ValueError(f"out must end in .png or .gif, got {str(out)!r}")
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[0] < 1 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 [F, H, W, 3] with F >= 1, got {frames.dtype} {frames.shape}")

    def write(tmp: str) -> None:
        if suffix == ".png":
            gap = np.full((frames.shape[1], 4, 3), 255, np.uint8)
            parts = []
            for f in frames:
                parts += [f, gap]
            Image.fromarray(np.concatenate(parts[:-1], axis=1)).save(tmp, format="PNG")
        else:
            images = [Image.fromarray(f) for f in frames]
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=gif_ms, loop=0)

    return atomic_write(out, write)
