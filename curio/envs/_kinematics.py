"""Poses, Euler angles and the differential inverse kinematics of the push.

Pose convention (used for the effector and the polyflap alike): a 6-D vector
``(x, y, z, rx, ry, rz)``: the position in metres in the arm's frame, then
three angles in radians such that the orientation is

    R = Rz(rz) @ Rx(rx) @ Ry(ry)

(intrinsic z, then x', then y''). The polyflap's fold runs along its y axis,
so a flip over the fold is a change of ``ry`` (pushing the standing flap
towards -x takes ``ry`` from 0 towards -pi/2), far from this convention's
singularity at ``rx = +-pi/2`` (a tip over the polyflap's side edge). Angles
are unwrapped along time by :func:`unwrap_angles`, so a flip never jumps by 2 pi.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

__all__ = ["euler_from_matrix", "matrix_from_euler", "unwrap_angles", "DifferentialIK"]


def euler_from_matrix(mat: np.ndarray) -> np.ndarray:
    """Angles ``(rx, ry, rz)`` of a rotation matrix with ``R = Rz Rx Ry``.

    Args:
        mat: a rotation matrix, shape [3, 3] or flat [9] (MuJoCo's ``xmat``).

    Examples:
        >>> import numpy as np
        >>> ang = np.array([0.1, -1.2, 2.0])
        >>> np.allclose(euler_from_matrix(matrix_from_euler(ang)), ang)
        True
    """
    m = np.asarray(mat, dtype=np.float64).reshape(3, 3)
    rx = math.asin(max(-1.0, min(1.0, m[2, 1])))
    ry = math.atan2(-m[2, 0], m[2, 2])
    rz = math.atan2(-m[0, 1], m[1, 1])
    return np.array([rx, ry, rz])


def matrix_from_euler(angles: np.ndarray) -> np.ndarray:
    """Rotation matrix ``Rz(rz) @ Rx(rx) @ Ry(ry)`` of angles ``(rx, ry, rz)`` (radians)."""
    rx, ry, rz = (float(a) for a in angles)
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    rot_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rot_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rot_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rot_z @ rot_x @ rot_y


def unwrap_angles(angles: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
    """Shift each angle by a multiple of 2 pi to lie within pi of ``previous``.

    Examples:
        >>> import numpy as np
        >>> unwrap_angles(np.array([-3.1]), np.array([3.1])).round(4)
        array([3.1832])
    """
    if previous is None:
        return angles
    return previous + np.remainder(angles - previous + np.pi, 2 * np.pi) - np.pi


@dataclasses.dataclass
class DifferentialIK:
    """Damped least-squares IK of the fingertip site over the arm's first five joints.

    A push starts from the closed-form pose of :meth:`planar_guess` (finger
    pointing down where it can, the wrist roll at zero) and follows the line
    by warm-started least-squares steps (:meth:`solve`).

    Args:
        model: the compiled scene.
        site: name of the fingertip site.
        joints: names of the joints IK may move (in order).
        damping: the damping lambda of the least-squares step (m).
    """

    model: mujoco.MjModel
    site: str = "fingertip_site"
    joints: tuple[str, ...] = ("j1_base_yaw", "j2_shoulder", "j3_elbow", "j4_wrist_pitch", "j5_wrist_roll")
    damping: float = 1e-3

    def __post_init__(self) -> None:
        m = self.model
        self._data = mujoco.MjData(m)
        self._site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, self.site)
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in self.joints]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jids])
        self._dadr = np.array([m.jnt_dofadr[j] for j in jids])
        self._low = m.jnt_range[jids, 0].copy()
        self._high = m.jnt_range[jids, 1].copy()
        self._jacp = np.zeros((3, m.nv))

    def site_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fingertip position [3] (m) and rotation matrix [3, 3] at joint angles ``q``."""
        d = self._data
        d.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, d)
        return d.site_xpos[self._site_id].copy(), d.site_xmat[self._site_id].reshape(3, 3).copy()

    def planar_guess(self, target: np.ndarray, lengths: tuple[float, float, float, float], tilt_margin: float = 0.05) -> np.ndarray:
        """A closed-form start for :meth:`solve`: the arm in the vertical plane through ``target``.

        Args:
            target: the fingertip point (m).
            lengths: (base height, upper arm, forearm, wrist + finger) (m).
            tilt_margin: how far (as a fraction of full stretch) the elbow stays from straight.

        The finger points straight down where the wrist can reach the point above
        the target, otherwise it leans outwards just enough; the elbow bends
        forwards.
        """
        base, l2, l3, l4 = lengths
        r = math.hypot(target[0], target[1])
        dz = target[2] - base
        d_max = (l2 + l3) * (1.0 - tilt_margin)
        tilt = 0.0
        for _ in range(60):  # bisection-free march: lean until the wrist is reachable
            wr, wz = r - l4 * math.sin(tilt), dz + l4 * math.cos(tilt)
            if math.hypot(wr, wz) <= d_max or tilt > math.radians(80):
                break
            tilt += math.radians(1.5)
        d = min(math.hypot(wr, wz), d_max)
        c3 = max(-1.0, min(1.0, (d * d - l2 * l2 - l3 * l3) / (2 * l2 * l3)))
        j3 = math.acos(c3)
        j2 = math.atan2(wr, wz) - math.atan2(l3 * math.sin(j3), l2 + l3 * math.cos(j3))
        j4 = (math.pi - tilt) - j2 - j3
        q = np.array([math.atan2(target[1], target[0]), j2, j3, j4, 0.0])
        return np.clip(q, self._low, self._high)

    def solve(self, target: np.ndarray, q_init: np.ndarray, iterations: int = 3, tol: float = 1e-7) -> np.ndarray:
        """Joint angles (for ``joints``) that put the fingertip at ``target`` (m).

        Damped least squares on the fingertip position: each iteration takes
        the smallest joint step that removes the position error, so that along
        a push (warm-started from the step before) the posture changes smoothly
        and the finger keeps roughly the orientation it started with. Takes at
        most ``iterations`` steps (fewer once a step moves the joints by less
        than ``tol`` rad) and respects the joint limits.
        """
        m, d = self.model, self._data
        q = np.array(q_init, dtype=np.float64)
        lam2 = np.eye(3) * self.damping**2
        for _ in range(iterations):
            d.qpos[self._qadr] = q
            mujoco.mj_kinematics(m, d)
            err = target - d.site_xpos[self._site_id]
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, self._jacp, None, self._site_id)
            jac = self._jacp[:, self._dadr]
            q_new = np.clip(q + jac.T @ np.linalg.solve(jac @ jac.T + lam2, err), self._low, self._high)
            done = np.abs(q_new - q).max() < tol
            q = q_new
            if done:
                break
        return q
