"""Offscreen pictures of a push: a PNG strip of frames, or an animated GIF or MP4.

Rendering uses MuJoCo's offscreen context through dm_control, whose backend is
chosen from ``MUJOCO_GL`` when dm_control is first imported: on a machine
without a display set ``MUJOCO_GL=egl`` (or ``osmesa``) before importing
``curio.envs`` (the scripts that render do so when it is unset and there is no
display). curio itself changes no environment variable.

A *ghost* is a second, translucent polyflap that does not collide, drawn at
poses the caller gives: a world model's forecast of the push
(:func:`curio.world_models.open_loop_forecast`) beside the simulated outcome.
It is a mocap body added to a copy of the scene's MJCF, used only to render:
the push itself is simulated in the scene as it is.
"""

from __future__ import annotations

import importlib.util
import os
import re
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
from dm_control.mujoco import Physics
from PIL import Image

from curio._checks import is_int
from curio._io import atomic_write
from curio.envs._commands import command_to_action
from curio.envs._kinematics import matrix_from_euler
from curio.envs._scene import SceneSpec, build_mjcf
from curio.envs.push import EPISODE_STEPS, load

__all__ = ["render_push", "save_frames"]

ANIMATION_FRAMES = 31
"""Frames of an animation by default: every third control step of a push (real time at 10 frames/s)."""

_GHOST_RGBA = (0.25, 0.55, 1.0, 0.45)
_SUFFIXES = (".png", ".gif", ".mp4")


def render_push(
    position: int,
    theta_deg: float,
    out: str | os.PathLike | None = None,
    *,
    frames: int | None = None,
    camera: str = "side",
    width: int = 320,
    height: int = 240,
    scene: SceneSpec | None = None,
    ghost: np.ndarray | Sequence | None = None,
    ghost_rgba: Sequence[float] = _GHOST_RGBA,
) -> np.ndarray:
    """Simulate one push and render ``frames`` evenly spaced pictures of it.

    Args:
        position: start position (1-18).
        theta_deg: direction angle (degrees, [60, 120]).
        out: where to save: ``*.png`` (the frames side by side), ``*.gif`` or
            ``*.mp4`` (an animation of the whole push; MP4 needs the ``video``
            extra); ``None`` saves nothing.
        frames: number of frames from the start pose to the push's end (>= 2;
            default: 31 for an animation, 6 otherwise).
        camera: a camera of the scene, ``"side"`` or ``"overview"``.
        width: frame width in pixels.
        height: frame height in pixels.
        scene: the scene (default: the original's).
        ghost: polyflap poses ``[91, 6]`` (metres, radians: what the environment
            observes as ``("next", "polyflap_pose")``, e.g. a world model's
            forecast) drawn as a translucent polyflap in each frame; ``None``:
            no ghost.
        ghost_rgba: the ghost's colour and opacity, four numbers in [0, 1].

    Returns:
        The frames, uint8 [frames, height, width, 3].

    Raises:
        ValueError: an argument outside what is accepted (named in the message).
        RuntimeError: offscreen rendering is not available.

    Examples:
        >>> render_push(17, 90.0, frames=2, width=64, height=48).shape
        (2, 48, 64, 3)
    """
    suffix = _check_out(out)
    if suffix == ".mp4":
        _check_video()  # before the push is simulated
    if frames is None:
        frames = ANIMATION_FRAMES if suffix in (".gif", ".mp4") else 6
    if not is_int(frames) or frames < 2:
        raise ValueError(f"frames must be an integer >= 2, got {frames!r}")
    for name, value, top in (("width", width, 640), ("height", height, 480)):
        if not is_int(value) or not 1 <= value <= top:
            raise ValueError(f"{name} must be an int in 1..{top} (the scene's offscreen buffer), got {value!r}")
    if camera not in ("side", "overview"):
        raise ValueError(f"camera must be 'side' or 'overview', got {camera!r}")
    poses = None if ghost is None else _check_ghost(ghost, ghost_rgba)
    env = load(scene=scene)
    action = command_to_action(position, theta_deg).numpy()
    viewer = None if poses is None else _GhostView(scene, ghost_rgba)
    env.reset()
    wanted = set(np.linspace(0, EPISODE_STEPS - 1, frames).round().astype(int).tolist())
    images = []
    for k in range(EPISODE_STEPS):
        env.step(action)
        if k in wanted:
            physics = env.physics if viewer is None else viewer.show(env.physics, poses[k])
            try:
                images.append(physics.render(height=height, width=width, camera_id=camera))
            except Exception as e:  # noqa: BLE001  (GLFW/EGL/OSMesa each raise their own errors)
                raise RuntimeError(
                    f"offscreen rendering failed ({type(e).__name__}: {e}); on a machine without a display set "
                    "MUJOCO_GL=egl (or osmesa) before importing curio.envs"
                ) from e
    stack = np.stack(images)
    if out is not None:
        save_frames(stack, out)
    return stack


def save_frames(frames: np.ndarray, out: str | os.PathLike, *, frame_ms: int = 100) -> Path:
    """Save frames [F, H, W, 3] as a PNG strip, a GIF or an MP4, atomically.

    A GIF's frames share one palette of at most 256 colours (flat colours stay
    exact), which keeps a whole push to a few hundred kilobytes; it loops, and
    a frame equal to the one before it only lengthens that one's time.

    Args:
        frames: uint8 RGB frames [F, H, W, 3], F >= 1.
        out: ``*.png`` (the frames side by side, 4 white columns between
            them), ``*.gif`` or ``*.mp4`` (needs ``imageio-ffmpeg``: the
            ``video`` extra).
        frame_ms: how long each frame of an animation shows (ms, >= 10).

    Returns:
        The path written.

    Examples:
        >>> import tempfile, numpy as np
        >>> from PIL import Image
        >>> grey = np.stack([np.full((8, 8, 3), v, np.uint8) for v in (0, 128, 255)])
        >>> Image.open(save_frames(grey, tempfile.mkdtemp() + "/grey.gif")).n_frames
        3
    """
    out = Path(out)
    suffix = _check_out(out)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[0] < 1 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 [F, H, W, 3] with F >= 1, got {frames.dtype} {frames.shape}")
    if not is_int(frame_ms) or frame_ms < 10:
        raise ValueError(f"frame_ms must be an int >= 10 (milliseconds), got {frame_ms!r}")
    if suffix == ".mp4":
        _check_video()

    def write(tmp: str) -> None:
        import imageio.v3 as iio

        if suffix == ".png":
            gap = np.full((frames.shape[1], 4, 3), 255, np.uint8)
            parts = []
            for f in frames:
                parts += [f, gap]
            Image.fromarray(np.concatenate(parts[:-1], axis=1)).save(tmp, format="PNG")
        elif suffix == ".gif":
            iio.imwrite(tmp, _shared_palette(frames), extension=".gif", duration=frame_ms, loop=0)
        else:
            iio.imwrite(tmp, frames, extension=".mp4", fps=1000.0 / frame_ms)

    return atomic_write(out, write)


def _check_out(out: str | os.PathLike | None) -> str | None:
    if out is None:
        return None
    suffix = Path(out).suffix.lower()
    if suffix not in _SUFFIXES:
        raise ValueError(f"out must end in .png, .gif or .mp4, got {str(out)!r}")
    return suffix


def _check_video() -> None:
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        raise ImportError("writing .mp4 needs imageio-ffmpeg; install it with pip install 'curio[video]'")


def _check_ghost(ghost: np.ndarray | Sequence, rgba: Sequence[float]) -> np.ndarray:
    try:
        poses = np.asarray(ghost.detach().cpu() if hasattr(ghost, "detach") else ghost, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"ghost must be polyflap poses [{EPISODE_STEPS}, 6] (metres, radians), got {type(ghost).__name__}") from e
    if poses.shape != (EPISODE_STEPS, 6) or not np.isfinite(poses).all():
        raise ValueError(f"ghost must be finite polyflap poses [{EPISODE_STEPS}, 6] (metres, radians), got shape {poses.shape}")
    values = np.asarray(rgba, dtype=np.float64) if isinstance(rgba, (Sequence, np.ndarray)) else np.zeros(0)
    if values.shape != (4,) or not ((values >= 0) & (values <= 1)).all():
        raise ValueError(f"ghost_rgba must be four numbers in [0, 1], got {rgba!r}")
    return poses


def _ghost_mjcf(scene: SceneSpec | None = None, rgba: Sequence[float] = _GHOST_RGBA) -> str:
    """The scene's MJCF with a translucent, collision-free copy of the polyflap as a mocap body ``polyflap_ghost``."""
    xml = build_mjcf(scene)
    body = re.search(r'<body name="polyflap" .*?</body>', xml, flags=re.S)
    if body is None:  # the scene's own MJCF always has it
        raise RuntimeError("the scene's MJCF has no polyflap body")
    colour = " ".join(f"{float(c):.6g}" for c in rgba)
    ghost = body.group(0).replace('<body name="polyflap" ', '<body name="polyflap_ghost" mocap="true" ')
    ghost = re.sub(r"\s*<(freejoint|site) [^>]*/>", "", ghost)
    ghost = re.sub(r'<geom name="(\w+)"', r'<geom name="\1_ghost" contype="0" conaffinity="0"', ghost)
    ghost = ghost.replace('material="polyflap_mat"', f'rgba="{colour}"')
    ghost = re.sub(r'\s(mass|friction)="[^"]*"', "", ghost)
    return xml.replace("</worldbody>", ghost + "\n  </worldbody>", 1)


class _GhostView:
    """A second physics of the scene plus the ghost, showing a simulated state with the ghost at a given pose."""

    def __init__(self, scene: SceneSpec | None, rgba: Sequence[float]) -> None:
        self.physics = Physics.from_xml_string(_ghost_mjcf(scene, rgba))
        self._mocap = int(self.physics.model.body_mocapid[self.physics.model.name2id("polyflap_ghost", "body")])

    def show(self, simulated: Physics, pose: np.ndarray) -> Physics:
        d = self.physics.data
        d.qpos[:] = simulated.data.qpos
        d.qvel[:] = simulated.data.qvel
        d.mocap_pos[self._mocap] = pose[:3]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, matrix_from_euler(pose[3:]).reshape(-1))
        d.mocap_quat[self._mocap] = quat
        self.physics.forward()
        return self.physics


def _shared_palette(frames: np.ndarray) -> np.ndarray:
    """The frames in one palette of at most 256 colours (median cut over all of them), as uint8 RGB."""
    sheet = Image.fromarray(frames.reshape(-1, *frames.shape[2:]))
    palette = sheet.quantize(colors=256 if len(sheet.getcolors(256) or ()) else 64, method=Image.Quantize.MEDIANCUT)
    return np.asarray(sheet.quantize(palette=palette, dither=Image.Dither.NONE).convert("RGB")).reshape(frames.shape)
