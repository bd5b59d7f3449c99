"""Pictures of polyflaps at rest on the table, for seeing what a family holds.

:func:`render_polyflap` renders one polyflap where the push scene lets it
settle (its resting pose, found by simulation), seen from a camera aimed at
it; ``scripts/render_polyflaps.py`` lays members of the named families out as
a grid (``docs/artefacts/objects/polyflaps.png``).
"""

from __future__ import annotations

import numpy as np

from curio._checks import is_int, is_real
from curio.envs._polyflaps import Polyflap
from curio.envs._scene import PolyflapSpec, SceneSpec

__all__ = ["render_polyflap"]


def render_polyflap(
    polyflap: PolyflapSpec | Polyflap,
    *,
    width: int = 240,
    height: int = 180,
    azimuth_deg: float = 135.0,
    elevation_deg: float = -40.0,
    distance: float = 0.38,
) -> np.ndarray:
    """One picture, uint8 ``[height, width, 3]``, of ``polyflap`` resting on the table (needs offscreen rendering).

    Args:
        polyflap: the object.
        width: image width in pixels (1..640).
        height: image height in pixels (1..480).
        azimuth_deg: the camera's azimuth about the polyflap (degrees, MuJoCo's convention).
        elevation_deg: the camera's elevation (degrees, negative looks down).
        distance: the camera's distance from the polyflap (m, > 0).

    Raises:
        ValueError: an argument outside what is accepted (named in the message).

    Examples:
        >>> from curio.envs import sample_polyflaps
        >>> render_polyflap(sample_polyflaps(1, family="triangles")[0], width=64, height=48).shape
        (48, 64, 3)
    """
    from dm_control.mujoco.engine import MovableCamera

    from curio.envs.push import load

    if not isinstance(polyflap, (PolyflapSpec, Polyflap)):
        raise ValueError(f"polyflap must be a PolyflapSpec or a Polyflap, got {type(polyflap).__name__}")
    for name, value, top in (("width", width, 640), ("height", height, 480)):
        if not is_int(value) or not 1 <= value <= top:
            raise ValueError(f"{name} must be an int in 1..{top} (the scene's offscreen buffer), got {value!r}")
    for name, value in (("azimuth_deg", azimuth_deg), ("elevation_deg", elevation_deg), ("distance", distance)):
        if not is_real(value) or not np.isfinite(value) or (name == "distance" and value <= 0):
            raise ValueError(f"{name} must be a finite number{' > 0' if name == 'distance' else ''}, got {value!r}")
    env = load(scene=SceneSpec(polyflap=polyflap))
    physics = env.physics
    task = env.task
    physics.set_polyflap_state(*task.rest_state)
    physics.forward()
    camera = MovableCamera(physics, height=height, width=width)
    body = physics.model.name2id("polyflap", "body")
    lookat = physics.data.xpos[body] + np.array([0.0, 0.0, 0.04])
    camera.set_pose(lookat, distance, azimuth_deg, elevation_deg)
    return camera.render()
