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

_BATCH_ALGEBRA_ROWS = 6  # from this many rows on, DifferentialIK.solve_many's algebra runs in numpy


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
        contiguous = (np.diff(self._qadr) == 1).all()
        self._qsel = slice(int(self._qadr[0]), int(self._qadr[-1]) + 1) if contiguous else self._qadr
        self._dadr = np.array([m.jnt_dofadr[j] for j in jids])
        self._low = m.jnt_range[jids, 0].copy()
        self._high = m.jnt_range[jids, 1].copy()
        self._jacp = np.zeros((3, m.nv))
        self._low_list, self._high_list = self._low.tolist(), self._high.tolist()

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

    def solve_many(self, targets: np.ndarray, q_init: np.ndarray, iterations: int = 3, tol: float = 1e-7) -> np.ndarray:
        """:meth:`solve` for many targets at once: ``targets`` [n, 3] (m), ``q_init`` [n, 5] -> [n, 5].

        Each row takes the same damped least-squares steps as :meth:`solve`
        (and stops after its own last one), but the 3x3 algebra is written
        out element by element (the normal matrix as a sum in a fixed order,
        its solve by cofactors) instead of calling LAPACK: a row's result is
        the same whatever else is in the batch, and does not depend on the
        BLAS kernels of the machine (AVX2 or AVX-512). It differs from
        :meth:`solve`'s by rounding only.

        Examples:
            >>> import numpy as np
            >>> from curio.envs.push import load
            >>> ik = DifferentialIK(load().physics.model.ptr)
            >>> q0 = np.array([[0.7, 0.4, 1.2, 1.4, 0.0]] * 2)
            >>> targets = np.stack([ik.site_pose(q0[0])[0] + [0.0, 0.0, 0.01], ik.site_pose(q0[1])[0]])
            >>> q = ik.solve_many(targets, q0, iterations=10)
            >>> float(np.abs(ik.site_pose(q[0])[0] - targets[0]).max()) < 1e-6, bool((q[1] == q0[1]).all())
            (True, True)
        """
        m, d = self.model, self._data
        targets = np.asarray(targets, dtype=np.float64)
        q = np.array(q_init, dtype=np.float64)
        n = len(q)
        pos = np.empty((n, 3))
        jacs = np.zeros((n, 3, m.nv))
        active = np.arange(n)
        sid = self._site_id
        # Per-row views made once (MuJoCo's arrays are fixed buffers): the loop below then costs one
        # copy in, three MuJoCo calls and one copy out per row, with no indexing by arrays.
        contiguous = isinstance(self._qsel, slice)
        qpos, qadr, site_xpos = d.qpos[self._qsel] if contiguous else None, self._qadr, d.site_xpos[sid]
        q_rows, pos_rows, jac_rows = list(q), list(pos), list(jacs)
        kinematics, com_pos, jac_site = mujoco.mj_kinematics, mujoco.mj_comPos, mujoco.mj_jacSite
        for _ in range(iterations):
            if not len(active):
                break
            for i in active.tolist():
                if contiguous:
                    qpos[:] = q_rows[i]
                else:
                    d.qpos[qadr] = q_rows[i]
                kinematics(m, d)
                pos_rows[i][:] = site_xpos
                com_pos(m, d)
                jac_site(m, d, jac_rows[i], None, sid)
            jac = jacs[active][:, :, self._dadr]  # [k, 3, 5]
            err = targets[active] - pos[active]  # [k, 3]
            q_old = q[active]
            if len(active) >= _BATCH_ALGEBRA_ROWS:
                q_new = self._dls_steps(jac, err, q_old)
            else:  # a few rows: the same arithmetic on Python floats (numpy's per-call cost dominates)
                q_new = np.array([self._dls_step(jac[r].tolist(), err[r].tolist(), q_old[r].tolist())
                                  for r in range(len(active))])
            q[active] = q_new
            active = active[~(np.abs(q_new - q_old).max(axis=1) < tol)]
        return q

    def _dls_steps(self, jac: np.ndarray, err: np.ndarray, q: np.ndarray) -> np.ndarray:
        """One damped least-squares step of each row ([k, 3, 5], [k, 3], [k, 5]), element by element."""
        lam2 = self.damping**2
        a = jac[:, :, None, 0] * jac[:, None, :, 0]  # A = J J^T + lam^2 I, summed over the joints in order
        for j in range(1, jac.shape[2]):
            a = a + jac[:, :, None, j] * jac[:, None, :, j]
        a00, a01, a02 = a[:, 0, 0] + lam2, a[:, 0, 1], a[:, 0, 2]
        a10, a11, a12 = a[:, 1, 0], a[:, 1, 1] + lam2, a[:, 1, 2]
        a20, a21, a22 = a[:, 2, 0], a[:, 2, 1], a[:, 2, 2] + lam2
        c00, c01, c02 = a11 * a22 - a12 * a21, a12 * a20 - a10 * a22, a10 * a21 - a11 * a20
        c10, c11, c12 = a02 * a21 - a01 * a22, a00 * a22 - a02 * a20, a01 * a20 - a00 * a21
        c20, c21, c22 = a01 * a12 - a02 * a11, a02 * a10 - a00 * a12, a00 * a11 - a01 * a10
        det = a00 * c00 + a01 * c01 + a02 * c02
        e0, e1, e2 = err[:, 0], err[:, 1], err[:, 2]
        x0 = (c00 * e0 + c10 * e1 + c20 * e2) / det
        x1 = (c01 * e0 + c11 * e1 + c21 * e2) / det
        x2 = (c02 * e0 + c12 * e1 + c22 * e2) / det
        step = jac[:, 0, :] * x0[:, None] + jac[:, 1, :] * x1[:, None] + jac[:, 2, :] * x2[:, None]
        return np.minimum(np.maximum(q + step, self._low), self._high)

    def _dls_step(self, jac: list, err: list, q: list) -> list:
        """:meth:`_dls_steps` of one row, on Python floats: the same operations in the same order."""
        lam2 = self.damping**2
        (j0, j1, j2), nj = jac, len(q)

        def dot(u, v):
            acc = u[0] * v[0]
            for k in range(1, nj):
                acc = acc + u[k] * v[k]
            return acc

        a00, a01, a02 = dot(j0, j0) + lam2, dot(j0, j1), dot(j0, j2)
        a10, a11, a12 = dot(j1, j0), dot(j1, j1) + lam2, dot(j1, j2)
        a20, a21, a22 = dot(j2, j0), dot(j2, j1), dot(j2, j2) + lam2
        c00, c01, c02 = a11 * a22 - a12 * a21, a12 * a20 - a10 * a22, a10 * a21 - a11 * a20
        c10, c11, c12 = a02 * a21 - a01 * a22, a00 * a22 - a02 * a20, a01 * a20 - a00 * a21
        c20, c21, c22 = a01 * a12 - a02 * a11, a02 * a10 - a00 * a12, a00 * a11 - a01 * a10
        det = a00 * c00 + a01 * c01 + a02 * c02
        e0, e1, e2 = err
        x0 = (c00 * e0 + c10 * e1 + c20 * e2) / det
        x1 = (c01 * e0 + c11 * e1 + c21 * e2) / det
        x2 = (c02 * e0 + c12 * e1 + c22 * e2) / det
        low, high = self._low_list, self._high_list
        return [min(max(q[k] + (j0[k] * x0 + j1[k] * x1 + j2[k] * x2), low[k]), high[k]) for k in range(nj)]
