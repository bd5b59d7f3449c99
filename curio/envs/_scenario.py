"""Scenarios of the push task: where outcomes are learnable, unlearnable or trivial.

The paper's scenario (the default, :meth:`Scenario.paper`) pushes the same
polyflap from the same resting state every time: every start position is
about equally learnable. :meth:`Scenario.distractor` splits the 18 start
positions into three sectors, after the unlearnable and trivial regions of
Oudeyer et al. 2007 and Baranes & Oudeyer 2009:

* **unlearnable** (default: the left column, positions 1, 4, 7, 10, 13, 16):
  before every push from these positions the polyflap–table sliding friction
  is drawn anew, uniformly in ``friction_range`` (hidden from the
  observations), and the polyflap's start pose is turned about the vertical
  by an angle uniform in ``±yaw_range_deg`` and moved by an offset uniform in
  ``±offset_range`` metres along x and y (visible in its first observed pose).
  The same command then gives different outcomes from push to push. On
  top of that, every observed polyflap pose of such a push carries Gaussian
  noise on its x, y and yaw (``observation_noise``: a planar tracker's error,
  drawn anew at each of the push's 91 observations), so that even a model that
  infers the friction and start pose from the first steps cannot predict the
  next observation better than the noise;
* **trivial** (default: the right column, 3, 6, 9, 12, 15, 18): the polyflap
  starts ``trivial_shift`` metres away (x, y), out of the fingertip's reach:
  the push moves nothing;
* **learnable**: the rest (the middle column), as in the paper.

Every draw comes from the generator given to :meth:`Scenario.perturb`; the
push task passes its ``random`` (``np.random.RandomState``), which
``make_push_env(seed=...)`` / ``env.set_seed`` control. A perturbation is a
:class:`PushPerturbation`: the polyflap's initial free-joint state and the
per-push friction values, applied with :meth:`PushPerturbation.apply` to a
``mujoco.MjModel``/``MjData`` pair, so that a batch path (``mujoco.rollout``
with one model copy per push, and the perturbed initial state) can apply
exactly what the TorchRL environment applies, draw for draw.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Sequence
from typing import Literal

import mujoco
import numpy as np
import torch

from curio._checks import is_real
from curio.envs._commands import ALL_START_POSITIONS, _is_position, check_start_positions
from curio.envs._scene import SceneSpec

__all__ = ["SCENARIOS", "Sector", "SECTORS", "PushPerturbation", "Scenario", "check_scenario"]

Sector = Literal["learnable", "unlearnable", "trivial"]
SECTORS: tuple[str, ...] = ("learnable", "unlearnable", "trivial")
SCENARIOS: tuple[str, ...] = ("paper", "distractor")

# Geoms whose sliding friction a perturbation sets (contacts take the larger of two coefficients).
_FRICTION_GEOMS: tuple[str, ...] = ("table", "lying_flap", "standing_flap")

# Observations of a push after the reset (curio.envs.push.EPISODE_STEPS; not imported: push imports this module).
_OBSERVATIONS = 91

# How far from 1 the norm of a free joint's quaternion may be (MuJoCo keeps it normalized to ~1e-15).
_QUAT_TOL = 1e-6


def _check_qpos(name: str, value: object) -> np.ndarray:
    """``value`` as float64 [7]: finite, its quaternion (entries 3-6) of unit norm within :data:`_QUAT_TOL`."""
    try:
        q = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be 7 finite numbers (position, unit quaternion w-x-y-z), got {value!r}") from None
    if q.shape != (7,) or not np.isfinite(q).all():
        raise ValueError(f"{name} must be 7 finite numbers (position, unit quaternion w-x-y-z), got shape {q.shape}"
                         + ("" if q.shape != (7,) else f" with non-finite entries {q.tolist()}"))
    norm = float(np.linalg.norm(q[3:]))
    if abs(norm - 1.0) > _QUAT_TOL:
        raise ValueError(f"{name}'s quaternion (entries 3-6) must have unit norm (within {_QUAT_TOL}), "
                         f"got norm {norm} of {q[3:].tolist()}")
    return q


@dataclasses.dataclass(frozen=True)
class PushPerturbation:
    """What a scenario does to one push: the polyflap's start state and the friction.

    Attributes:
        position: the push's start position (1-18).
        sector: the position's sector.
        polyflap_qpos: the polyflap free joint's initial ``qpos`` [7]
            (position, unit quaternion w-x-y-z); its initial velocity is 0.
        friction: the sliding friction of the table and of both flaps (so
            that the polyflap–table contact has exactly this coefficient; the
            fingertip's own, larger, coefficient still rules its contacts).
        pose_noise: what is added to the observed polyflap pose at each of the
            push's observations, float32 ``[91, 6]`` (zero but for x, y and
            yaw), or None (the observations are the physics' poses).
    """

    position: int
    sector: Sector
    polyflap_qpos: np.ndarray
    friction: float
    pose_noise: np.ndarray | None = None

    def __post_init__(self) -> None:
        # Checks only: the fields are kept as given (the physics gets exactly these values).
        if not _is_position(self.position):
            raise ValueError(f"PushPerturbation.position must be a start position in 1..18, got {self.position!r}")
        if not isinstance(self.sector, str) or self.sector not in SECTORS:
            raise ValueError(f"PushPerturbation.sector must be one of {list(SECTORS)}, got {self.sector!r}")
        _check_qpos("PushPerturbation.polyflap_qpos", self.polyflap_qpos)
        f = self.friction
        if not (is_real(f) and math.isfinite(f) and f > 0):
            raise ValueError(f"PushPerturbation.friction must be a finite number > 0, got {f!r}")
        noise = self.pose_noise
        if noise is not None:
            if not isinstance(noise, np.ndarray) or noise.dtype != np.float32 or noise.shape != (_OBSERVATIONS, 6):
                got = (f"{noise.dtype} array of shape {noise.shape}" if isinstance(noise, np.ndarray)
                       else type(noise).__name__)
                raise ValueError(f"PushPerturbation.pose_noise must be None or a float32 array of shape "
                                 f"({_OBSERVATIONS}, 6), got {got}")
            if not np.isfinite(noise).all():
                raise ValueError("PushPerturbation.pose_noise must be finite, got non-finite entries")

    def observe(self, step: int, pose: np.ndarray) -> np.ndarray:
        """The observed polyflap pose (float32 [6]) of the push's observation ``step`` (0-90) of ``pose``.

        The pose is cast to float32 first and the noise added in float32, the
        same operation on every path (the TorchRL environment, the batch path).

        Raises:
            ValueError: If ``step`` is not an int in 0..90 or ``pose`` is not 6 numbers.
        """
        if not (isinstance(step, numbers.Integral) and not isinstance(step, (bool, np.bool_))
                and 0 <= step < _OBSERVATIONS):
            raise ValueError(f"step must be an int in 0..{_OBSERVATIONS - 1}, got {step!r}")
        pose = np.asarray(pose)
        if pose.shape != (6,):
            raise ValueError(f"pose must be a polyflap pose of shape (6,), got shape {pose.shape}")
        pose = pose.astype(np.float32)
        return pose if self.pose_noise is None else pose + self.pose_noise[step]

    def apply(self, model: mujoco.MjModel, data: mujoco.MjData | None = None) -> None:
        """Write the friction into ``model`` and (with ``data``) the polyflap's state into ``data``.

        Args:
            model: a model of the push scene (``physics.model.ptr``, or a copy per push).
            data: its data (``physics.data.ptr``), or None to set the model only
                (a batch path then puts :attr:`polyflap_qpos` in the initial state).

        Raises:
            ValueError: If ``model`` is not a model of the push scene, or
                ``data`` not None nor a ``mujoco.MjData`` of its size.
        """
        if not isinstance(model, mujoco.MjModel):
            raise ValueError(f"model must be a mujoco.MjModel, got {type(model).__name__}")
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in _FRICTION_GEOMS]
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "polyflap_free")
        if min(ids) < 0 or joint < 0:
            raise ValueError("model must be a model of the push scene (geoms table, lying_flap, standing_flap)")
        body = int(model.jnt_bodyid[joint])
        ids += [g for g in range(model.ngeom) if model.geom_bodyid[g] == body and g not in ids]  # a concave piece's parts
        if data is not None:
            if not isinstance(data, mujoco.MjData):
                raise ValueError(f"data must be a mujoco.MjData or None, got {type(data).__name__}")
            if data.qpos.shape != (model.nq,) or data.qvel.shape != (model.nv,):
                raise ValueError(f"data must be a mujoco.MjData of model (nq {model.nq}, nv {model.nv}), "
                                 f"got nq {data.qpos.shape[0]}, nv {data.qvel.shape[0]}")
        model.geom_friction[ids, 0] = self.friction
        if data is not None:
            q, v = int(model.jnt_qposadr[joint]), int(model.jnt_dofadr[joint])
            data.qpos[q : q + 7] = self.polyflap_qpos
            data.qvel[v : v + 6] = 0.0


def _check_range(name: str, value: object, low: float, high: float) -> tuple[float, float]:
    if not (isinstance(value, Sequence) and not isinstance(value, (str, bytes)) and len(value) == 2):
        raise ValueError(f"Scenario.{name} must be a pair (low, high), got {value!r}")
    if not all(is_real(v) for v in value):
        raise ValueError(f"Scenario.{name} must be a pair of numbers (low, high) (not strings or bools), got {value!r}")
    lo, hi = (float(v) for v in value)
    if not (math.isfinite(lo) and math.isfinite(hi) and low < lo <= hi <= high):
        raise ValueError(f"Scenario.{name} must satisfy {low} < low <= high <= {high}, got {value!r}")
    return lo, hi


def _check_positions(name: str, value: object) -> tuple[int, ...]:
    """Scenario's ``name`` (a sequence of start positions, () for none) sorted, or a ValueError naming it."""
    if isinstance(value, (np.ndarray, torch.Tensor)):
        value = value.tolist()
    if (value is None or isinstance(value, (str, bytes, numbers.Number)) or not hasattr(value, "__iter__")
            or not hasattr(value, "__len__")):
        raise ValueError(f"Scenario.{name} must be a sequence of start positions in 1..18 (() for none), got {value!r}")
    if len(value) == 0:
        return ()
    try:
        return tuple(check_start_positions(value))
    except ValueError as e:
        raise ValueError(f"Scenario.{name}: {e}") from None


@dataclasses.dataclass(frozen=True)
class Scenario:
    """Which start positions are unlearnable or trivial, and how.

    Attributes:
        name: a label (``"paper"``, ``"distractor"`` or your own).
        unlearnable_positions: start positions whose pushes are perturbed anew every push.
        trivial_positions: start positions whose pushes start far from the
            polyflap (disjoint from ``unlearnable_positions``).
        friction_range: (low, high) of the polyflap–table sliding friction of
            an unlearnable push, in (0, 2] (the scene's are 0.5).
        yaw_range_deg: half-width of the uniform turn of the polyflap's start
            pose about the vertical of an unlearnable push (degrees, in [0, 45]).
        offset_range: half-width of the uniform x and y offsets of the
            polyflap's start pose of an unlearnable push (m, in [0, 0.02]:
            more could put the fingertip inside the polyflap at the start).
        trivial_shift: (x, y) by which the polyflap starts moved for a
            trivial push (m; its length must be at least 0.3, beyond the
            fingertip's reach).
        observation_noise: (position SD in m, in [0, 0.02]; yaw SD in rad,
            in [0, 0.2]) of the Gaussian noise on the observed x, y and yaw of
            every pose of an unlearnable push (z, roll and pitch stay exact);
            (0, 0) observes the physics' poses.

    Examples:
        >>> import numpy as np
        >>> from curio.envs import Scenario, SceneSpec
        >>> s = Scenario.distractor()
        >>> s.sector(1), s.sector(2), s.sector(3)
        ('unlearnable', 'learnable', 'trivial')
        >>> rest = np.array([0.2, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0])
        >>> p = s.perturb(4, SceneSpec(), rest, np.random.RandomState(0))
        >>> p.sector, 0.1 <= p.friction <= 1.0
        ('unlearnable', True)
        >>> s.perturb(3, SceneSpec(), rest, np.random.RandomState(0)).polyflap_qpos[:2].round(2).tolist()
        [0.2, 0.55]
    """

    name: str = "paper"
    unlearnable_positions: tuple[int, ...] = ()
    trivial_positions: tuple[int, ...] = ()
    friction_range: tuple[float, float] = (0.1, 1.0)
    yaw_range_deg: float = 25.0
    offset_range: float = 0.008
    trivial_shift: tuple[float, float] = (0.0, 0.35)
    observation_noise: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Scenario.name must be a non-empty string, got {self.name!r}")
        for field in ("unlearnable_positions", "trivial_positions"):
            object.__setattr__(self, field, _check_positions(field, getattr(self, field)))
        both = set(self.unlearnable_positions) & set(self.trivial_positions)
        if both:
            raise ValueError(f"Scenario.unlearnable_positions and trivial_positions must be disjoint, both hold {sorted(both)}")
        object.__setattr__(self, "friction_range", _check_range("friction_range", self.friction_range, 0.0, 2.0))
        for field, high in (("yaw_range_deg", 45.0), ("offset_range", 0.02)):
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0.0 <= v <= high):
                raise ValueError(f"Scenario.{field} must be a number in [0, {high}], got {v!r}")
            object.__setattr__(self, field, float(v))
        shift = self.trivial_shift
        if not (isinstance(shift, Sequence) and not isinstance(shift, (str, bytes)) and len(shift) == 2
                and all(is_real(v) and math.isfinite(v) for v in shift)):
            raise ValueError(f"Scenario.trivial_shift must be 2 finite numbers (x, y) in m, got {shift!r}")
        if math.hypot(*shift) < 0.3:
            raise ValueError(f"Scenario.trivial_shift must be at least 0.3 m long (out of reach), got {shift!r}")
        object.__setattr__(self, "trivial_shift", (float(shift[0]), float(shift[1])))
        noise = self.observation_noise
        if not (isinstance(noise, Sequence) and len(noise) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in noise)
                and all(math.isfinite(v) for v in noise) and 0.0 <= noise[0] <= 0.02 and 0.0 <= noise[1] <= 0.2):
            raise ValueError("Scenario.observation_noise must be (position SD in [0, 0.02] m, yaw SD in [0, 0.2] rad), "
                             f"got {noise!r}")
        object.__setattr__(self, "observation_noise", (float(noise[0]), float(noise[1])))

    @classmethod
    def paper(cls) -> Scenario:
        """The paper's scenario: every push from the same resting state (no sector perturbed)."""
        return cls(name="paper")

    @classmethod
    def distractor(cls, **overrides: object) -> Scenario:
        """Left column unlearnable, right column trivial, middle column learnable (see the module).

        The unlearnable pushes' observations carry 3 mm of noise on x and y and
        0.03 rad (1.7 degrees) on yaw (``observation_noise``); pass
        ``observation_noise=(0, 0)`` for the variant without it.
        """
        fields = {"name": "distractor", "unlearnable_positions": (1, 4, 7, 10, 13, 16),
                  "trivial_positions": (3, 6, 9, 12, 15, 18), "observation_noise": (0.003, 0.03), **overrides}
        return cls(**fields)  # type: ignore[arg-type]

    @property
    def is_paper(self) -> bool:
        """Whether no position is perturbed (the environment then draws nothing and touches nothing)."""
        return not self.unlearnable_positions and not self.trivial_positions

    def sector(self, position: int) -> Sector:
        """The sector of a start position.

        Raises:
            ValueError: If ``position`` is not a start position (1-18).
        """
        if isinstance(position, bool) or position not in ALL_START_POSITIONS:
            raise ValueError(f"position must be a start position in 1..18, got {position!r}")
        if position in self.unlearnable_positions:
            return "unlearnable"
        if position in self.trivial_positions:
            return "trivial"
        return "learnable"

    def positions(self, sector: Sector) -> tuple[int, ...]:
        """The start positions of a sector.

        Raises:
            ValueError: If ``sector`` is not one of :data:`SECTORS`.
        """
        if sector not in SECTORS:
            raise ValueError(f"sector must be one of {list(SECTORS)}, got {sector!r}")
        return tuple(p for p in ALL_START_POSITIONS if self.sector(p) == sector)

    def perturb(
        self, position: int, scene: SceneSpec, rest_qpos: np.ndarray, rng: np.random.RandomState
    ) -> PushPerturbation:
        """The perturbation of one push from ``position``.

        Draws from ``rng`` only for an unlearnable push: four numbers in this
        order, the friction, the yaw, the x and the y offsets (all uniform),
        then, with ``observation_noise`` other than (0, 0), ``[91, 3]``
        standard normals (the x, y and yaw noise of each observation).

        Args:
            position: the push's start position.
            scene: the scene (its table and polyflap friction are the nominal values).
            rest_qpos: the polyflap's resting free-joint ``qpos`` [7].
            rng: the generator of the draws (the task's ``random``).

        Returns:
            The :class:`PushPerturbation` (nominal friction and the resting
            state for a learnable push).

        Raises:
            ValueError: On a bad ``position``, ``scene``, ``rest_qpos`` or ``rng``.
        """
        sector = self.sector(position)
        if not isinstance(scene, SceneSpec):
            raise ValueError(f"scene must be a SceneSpec, got {type(scene).__name__}")
        rest = _check_qpos("rest_qpos", rest_qpos)
        if not isinstance(rng, np.random.RandomState):
            raise ValueError(f"rng must be a np.random.RandomState, got {type(rng).__name__}")
        _check_one_friction(scene)
        qpos = rest.copy()
        if sector == "unlearnable":
            friction = float(rng.uniform(*self.friction_range))
            yaw = math.radians(float(rng.uniform(-self.yaw_range_deg, self.yaw_range_deg)))
            dx, dy = (float(v) for v in rng.uniform(-self.offset_range, self.offset_range, size=2))
            turn = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
            quat = np.empty(4)
            mujoco.mju_mulQuat(quat, turn, rest[3:])
            qpos[3:] = quat / np.linalg.norm(quat)
            qpos[0] += dx
            qpos[1] += dy
            noise = None
            if self.observation_noise != (0.0, 0.0):
                z = rng.standard_normal((_OBSERVATIONS, 3))
                noise = np.zeros((_OBSERVATIONS, 6), np.float32)
                noise[:, 0:2] = (z[:, 0:2] * self.observation_noise[0]).astype(np.float32)
                noise[:, 5] = (z[:, 2] * self.observation_noise[1]).astype(np.float32)
            return PushPerturbation(position, sector, qpos, friction, noise)
        if sector == "trivial":
            qpos[0] += self.trivial_shift[0]
            qpos[1] += self.trivial_shift[1]
        return PushPerturbation(position, sector, qpos, float(scene.polyflap.friction))

    def to_dict(self) -> dict:
        """A JSON-ready description (for run metadata)."""
        return dataclasses.asdict(self)


def _check_one_friction(scene: SceneSpec) -> None:
    """A perturbed scenario draws one coefficient for the table and the polyflap: ``scene`` must give them equal."""
    if scene.table_friction != scene.polyflap.friction:
        raise ValueError(
            "scene must have equal table and polyflap friction in a perturbed scenario "
            f"(one coefficient is set for both), got {scene.table_friction} and {scene.polyflap.friction}"
        )


def check_scenario(scenario: Scenario | str | None) -> Scenario:
    """A :class:`Scenario` from itself, a name in :data:`SCENARIOS`, or None (the paper's).

    Examples:
        >>> check_scenario("distractor").unlearnable_positions
        (1, 4, 7, 10, 13, 16)
        >>> check_scenario(None).is_paper
        True
    """
    if scenario is None:
        return Scenario.paper()
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, str) and scenario in SCENARIOS:
        return getattr(Scenario, scenario)()
    raise ValueError(f"scenario must be a Scenario, one of {list(SCENARIOS)} or None, got {scenario!r}")
