"""The pushing scene as MJCF, built in code: a table, a Katana-like arm, a polyflap.

Frames and units: the world frame is the arm's frame (its base on the table top
at the origin, z up); lengths are metres, angles radians unless a name says
``_deg``, masses kilograms.

The arm is modelled on the Neuronics Katana 300 6M180: five revolute joints
(base yaw, shoulder, elbow and wrist pitch, wrist roll) plus a finger joint that
is held at zero, the published link lengths and joint ranges, primitive geoms
only, and a ball fingertip. Only the fingertip collides (with the polyflap and
the table); the arm's links are visual, which keeps the push a push of the
fingertip, as in the original scenario.

The polyflap is a sheet folded once: by default two rectangular flaps joined
along the fold, one lying on the table and one standing (:class:`PolyflapSpec`);
any outline and fold is a :class:`curio.envs.Polyflap`. Its body frame sits on the
table at the middle of the fold line, x along the lying flap, y along the fold.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

from curio._checks import is_real
from curio.envs._polyflaps import Polyflap

__all__ = ["ARM_JOINTS", "ArmSpec", "PolyflapSpec", "SceneSpec", "build_mjcf"]


def _number(owner: str, name: str, value: object, what: str = "a finite number") -> float:
    """``value`` as a float if it is a finite real number (not a bool or a string), else a ValueError naming it."""
    if not is_real(value) or not math.isfinite(value):
        raise ValueError(f"{owner}.{name} must be {what}, got {value!r}")
    return float(value)


def _positive(owner: str, name: str, value: object) -> None:
    if _number(owner, name, value, "a finite number > 0") <= 0:
        raise ValueError(f"{owner}.{name} must be a finite number > 0, got {value!r}")


def _friction(owner: str, name: str, value: object) -> None:
    if not 0.0 < _number(owner, name, value, "a number in (0, 2]") <= 2.0:
        raise ValueError(f"{owner}.{name} must lie in (0, 2], got {value!r}")


def _from_fields(cls: type, d: object, where: str) -> dict:
    """The fields of dataclass ``cls`` from a dict with exactly those keys (for :meth:`SceneSpec.from_dict`)."""
    names = [f.name for f in dataclasses.fields(cls)]
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be a dict with the fields {names}, got {type(d).__name__}")
    missing, unknown = [k for k in names if k not in d], sorted(map(str, set(d) - set(names)))
    if missing or unknown:
        raise ValueError(f"{where} must have exactly the fields {names}: missing {missing}, unknown {unknown}")
    return dict(d)

# The arm's joints, base to finger; actuator k drives joint k.
ARM_JOINTS: tuple[str, ...] = ("j1_base_yaw", "j2_shoulder", "j3_elbow", "j4_wrist_pitch", "j5_wrist_roll", "j6_finger")


@dataclasses.dataclass(frozen=True)
class PolyflapSpec:
    """Shape and material of the polyflap.

    Attributes:
        lying_length: length of the lying flap, away from the fold (m).
        standing_height: height of the standing flap, away from the fold (m).
        width: length of the fold line, shared by both flaps (m).
        fold_angle_deg: angle between the two flaps (degrees, in (20, 160)).
        thickness: sheet thickness (m).
        mass: total mass, spread over both flaps by area (kg).
        friction: sliding friction coefficient of the polyflap's surfaces.
            MuJoCo has one Coulomb coefficient where the original's PhysX
            scene had 0.4 static / 0.2 dynamic; 0.5 is the value at which
            both affordances are common (``scripts/collect_dataset.py`` prints
            the outcome rates).
        position: p_0, the fold's middle on the table, in the arm's frame (m).
        yaw_deg: rotation of the polyflap about the vertical at p_0 (degrees).
    """

    lying_length: float = 0.1
    standing_height: float = 0.1
    width: float = 0.1
    fold_angle_deg: float = 90.0
    thickness: float = 0.002
    mass: float = 0.05
    friction: float = 0.5
    position: tuple[float, float, float] = (0.2, 0.2, 0.0)
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lying_length", "standing_height", "width", "thickness", "mass"):
            _positive("PolyflapSpec", name, getattr(self, name))
        if not 20.0 < _number("PolyflapSpec", "fold_angle_deg", self.fold_angle_deg, "a number in (20, 160) degrees") < 160.0:
            raise ValueError(
                f"PolyflapSpec.fold_angle_deg must lie in (20, 160) degrees, got {self.fold_angle_deg!r}"
            )
        _friction("PolyflapSpec", "friction", self.friction)
        if self.thickness >= 0.25 * min(self.lying_length, self.standing_height, self.width):
            raise ValueError("PolyflapSpec.thickness must be under a quarter of every flap dimension")
        pos = self.position
        if (not isinstance(pos, (tuple, list)) or len(pos) != 3
                or not all(not isinstance(v, bool) and isinstance(v, numbers.Real) and math.isfinite(v) for v in pos)):
            raise ValueError(f"PolyflapSpec.position must be 3 finite numbers (x, y, z in m), got {pos!r}")
        object.__setattr__(self, "position", tuple(float(v) for v in pos))
        _number("PolyflapSpec", "yaw_deg", self.yaw_deg)

    @property
    def standing_centre_local(self) -> tuple[float, float, float]:
        """Centre of the standing flap in the polyflap's frame (m)."""
        a = math.radians(self.fold_angle_deg)
        h, t = self.standing_height, self.thickness
        # The inner face starts at the fold and runs along u = (cos a, 0, sin a);
        # the box lies on the outer side n = (-sin a, 0, cos a).
        return (0.5 * h * math.cos(a) - 0.5 * t * math.sin(a), 0.0, 0.5 * h * math.sin(a) + 0.5 * t * math.cos(a))

    @property
    def standing_normal_local(self) -> tuple[float, float, float]:
        """Unit normal of the standing flap pointing away from the lying flap ("front")."""
        a = math.radians(self.fold_angle_deg)
        return (-math.sin(a), 0.0, math.cos(a))

    @property
    def standing_half_span(self) -> float:
        """Half the standing flap's extent along the fold (m)."""
        return 0.5 * self.width

    @property
    def standing_top(self) -> float:
        """Height of the standing flap's top edge above the table (m, on its inner face)."""
        return self.standing_height * math.sin(math.radians(self.fold_angle_deg))

    def mjcf(self, material: str = "polyflap_mat") -> tuple[str, str]:
        """The mesh assets (none) and the two box geoms ``lying_flap`` and ``standing_flap`` (MJCF fragments)."""
        t = self.thickness
        area_lying = self.lying_length * self.width
        area_standing = self.standing_height * self.width
        m_lying = self.mass * area_lying / (area_lying + area_standing)
        m_standing = self.mass - m_lying
        cx, _, cz = self.standing_centre_local
        # The standing flap box is rotated about y so that its long axis runs along
        # the fold direction (cos a, 0, sin a); MuJoCo's euler is in degrees here.
        standing_pitch_deg = -(self.fold_angle_deg - 90.0)
        geoms = f"""<geom name="lying_flap" type="box" material="{material}" mass="{m_lying:.6g}"
            pos="{_f(self.lying_length / 2, 0, t / 2)}" size="{_f(self.lying_length / 2, self.width / 2, t / 2)}"
            friction="{self.friction:.6g} 0.005 0.0001"/>
      <geom name="standing_flap" type="box" material="{material}" mass="{m_standing:.6g}"
            pos="{_f(cx, 0, cz)}" euler="0 {standing_pitch_deg:.6g} 0"
            size="{_f(t / 2, self.width / 2, self.standing_height / 2)}" friction="{self.friction:.6g} 0.005 0.0001"/>"""
        return "", geoms


@dataclasses.dataclass(frozen=True)
class ArmSpec:
    """Kinematics of the Katana 300 6M180 as modelled here.

    Link lengths are the published ones (m); the joint ranges are the published
    angular ranges (degrees) placed about this model's zero pose, which points
    the arm straight up.

    Attributes:
        base_height: base to shoulder axis (m).
        upper_arm: shoulder to elbow (m).
        forearm: elbow to wrist-pitch axis (m).
        wrist: wrist-pitch axis to the finger joint (m).
        finger: finger joint to the fingertip ball's centre (m).
        fingertip_radius: radius of the ball fingertip (m).
        fingertip_friction: sliding friction of the fingertip (a rubber ball;
            contacts take the larger of the two surfaces' coefficients).
        joint_ranges_deg: (low, high) per joint, J1..J6 (degrees).
        kp: stiffness of the joints' position servos (N m / rad).
    """

    base_height: float = 0.2015
    upper_arm: float = 0.19
    forearm: float = 0.139
    wrist: float = 0.1523
    finger: float = 0.1505
    fingertip_radius: float = 0.015
    fingertip_friction: float = 1.0
    joint_ranges_deg: tuple[tuple[float, float], ...] = (
        (-169.5, 169.5),  # J1 base yaw: 339 deg published range
        (-31.0, 101.0),  # J2 shoulder pitch: 132 deg
        (-120.5, 120.5),  # J3 elbow pitch: 241 deg
        (-118.0, 118.0),  # J4 wrist pitch: 236 deg
        (-168.5, 168.5),  # J5 wrist roll: 337 deg
        (-5.0, 5.0),  # J6 finger: static, held at 0
    )
    kp: float = 300.0

    def __post_init__(self) -> None:
        for name in ("base_height", "upper_arm", "forearm", "wrist", "finger", "fingertip_radius", "kp"):
            _positive("ArmSpec", name, getattr(self, name))
        _friction("ArmSpec", "fingertip_friction", self.fingertip_friction)
        if self.fingertip_radius >= self.finger:
            raise ValueError(f"ArmSpec.fingertip_radius must be under ArmSpec.finger ({self.finger!r}), got {self.fingertip_radius!r}")
        ranges = self.joint_ranges_deg
        ok = isinstance(ranges, (tuple, list)) and len(ranges) == len(ARM_JOINTS) and all(
            isinstance(r, (tuple, list)) and len(r) == 2
            and all(not isinstance(v, bool) and isinstance(v, numbers.Real) and math.isfinite(v) for v in r)
            and r[0] < r[1] for r in ranges
        )
        if not ok:
            raise ValueError(
                f"ArmSpec.joint_ranges_deg must be {len(ARM_JOINTS)} pairs (low, high) of finite degrees with low < high, got {ranges!r}"
            )
        object.__setattr__(self, "joint_ranges_deg", tuple((float(lo), float(hi)) for lo, hi in ranges))


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Everything that defines the simulated scene.

    Attributes:
        polyflap: the pushed object: the paper's two rectangles
            (:class:`PolyflapSpec`) or any outline and fold (:class:`Polyflap`).
        arm: the robot arm.
        table_friction: sliding friction of the table top (see
            :attr:`PolyflapSpec.friction`).
        physics_timestep: MuJoCo integration step (s); 1/30 s must be a
            whole multiple of it.
    """

    polyflap: PolyflapSpec | Polyflap = dataclasses.field(default_factory=PolyflapSpec)
    arm: ArmSpec = dataclasses.field(default_factory=ArmSpec)
    table_friction: float = 0.5
    physics_timestep: float = 1.0 / 600.0  # chosen by measurement: docs/physics_step.md

    def __post_init__(self) -> None:
        if not isinstance(self.polyflap, (PolyflapSpec, Polyflap)):
            raise ValueError(f"SceneSpec.polyflap must be a PolyflapSpec or a Polyflap, got {type(self.polyflap).__name__}")
        if not isinstance(self.arm, ArmSpec):
            raise ValueError(f"SceneSpec.arm must be an ArmSpec, got {type(self.arm).__name__}")
        _friction("SceneSpec", "table_friction", self.table_friction)
        step = _number("SceneSpec", "physics_timestep", self.physics_timestep, "a number of seconds > 0 dividing 1/30 s")
        ratio = (1.0 / 30.0) / step if step > 0 else 0.0
        if not (step > 0 and abs(ratio - round(ratio)) < 1e-6 and 1 <= round(ratio) <= 100_000):
            raise ValueError(
                f"SceneSpec.physics_timestep must divide 1/30 s a whole number of times, got {self.physics_timestep!r}"
            )

    def to_dict(self) -> dict:
        """A JSON-ready description (used in dataset metadata)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> SceneSpec:
        """Inverse of :meth:`to_dict`; every field is checked, and a bad one named.

        Raises:
            ValueError: a missing, unknown or malformed field.

        Examples:
            >>> SceneSpec.from_dict(SceneSpec().to_dict()) == SceneSpec()
            True
            >>> tri = SceneSpec(polyflap=Polyflap(outline=((-0.1, -0.06), (0.1, 0.0), (-0.1, 0.06))))
            >>> SceneSpec.from_dict(tri.to_dict()) == tri
            True
        """
        top = _from_fields(cls, d, "scene")
        general = isinstance(top["polyflap"], dict) and "outline" in top["polyflap"]
        poly = _from_fields(Polyflap if general else PolyflapSpec, top["polyflap"], "scene.polyflap")
        for name in ("position", "fold_point", "outline"):
            if isinstance(poly.get(name), list):
                poly[name] = tuple(tuple(v) if isinstance(v, list) else v for v in poly[name])
        arm = _from_fields(ArmSpec, top["arm"], "scene.arm")
        if isinstance(arm["joint_ranges_deg"], list):
            arm["joint_ranges_deg"] = tuple(tuple(r) if isinstance(r, list) else r for r in arm["joint_ranges_deg"])
        try:
            return cls(polyflap=(Polyflap if general else PolyflapSpec)(**poly), arm=ArmSpec(**arm),
                       table_friction=top["table_friction"], physics_timestep=top["physics_timestep"])
        except ValueError as e:
            raise ValueError(f"scene: {e}") from None


def _f(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def build_mjcf(spec: SceneSpec | None = None) -> str:
    """Return the scene's MJCF as a string; every element carries a name.

    Args:
        spec: the scene; defaults to the original's setup.

    Examples:
        >>> import mujoco
        >>> model = mujoco.MjModel.from_xml_string(build_mjcf())
        >>> model.nu, model.njnt
        (6, 7)
    """
    spec = spec or SceneSpec()
    pf, arm = spec.polyflap, spec.arm
    meshes, flap_geoms = pf.mjcf()
    meshes = "\n    " + meshes if meshes else ""
    px, py, pz = pf.position
    ranges = arm.joint_ranges_deg
    r = arm.fingertip_radius
    link_r = 0.025  # visual radius of the arm's links (m)

    def ctrlrange(idx: int) -> str:
        # ctrlrange is not converted by compiler angle="degree": radians here.
        return _f(*(math.radians(v) for v in ranges[idx]))

    def joint(idx: int, axis: str) -> str:
        lo, hi = ranges[idx]
        return f'<joint name="{ARM_JOINTS[idx]}" type="hinge" axis="{axis}" range="{_f(lo, hi)}" damping="0.5" armature="0.01"/>'

    actuators = "\n".join(
        f'    <position name="a{i + 1}_{joint.split("_", 1)[1]}" joint="{joint}" kp="{arm.kp:.6g}" dampratio="1" ctrlrange="{ctrlrange(i)}"/>'
        for i, joint in enumerate(ARM_JOINTS)
    )
    return f"""<mujoco model="curio_push">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="{spec.physics_timestep!r}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <default>
    <default class="arm_link">
      <geom type="capsule" contype="0" conaffinity="0" rgba="0.55 0.57 0.6 1" density="600"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.8 0.76" rgb2="0.74 0.72 0.68" width="256" height="256"/>
    <material name="table_mat" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <material name="polyflap_mat" rgba="0.85 0.55 0.2 1"/>
    <material name="fingertip_mat" rgba="0.15 0.35 0.85 1"/>{meshes}
  </asset>
  <worldbody>
    <light name="key_light" pos="0.3 -0.4 1.2" dir="-0.1 0.4 -1" diffuse="0.8 0.8 0.8"/>
    <light name="fill_light" pos="-0.3 0.6 1.0" dir="0.3 -0.3 -1" diffuse="0.3 0.3 0.3"/>
    <camera name="side" pos="{_f(px + 0.03, py - 0.42, 0.24)}" xyaxes="1 0 0 0 0.45 0.89"/>
    <camera name="overview" pos="0.75 -0.35 0.75" xyaxes="0.5 0.866 0 -0.55 0.32 0.77"/>
    <geom name="table" type="plane" pos="0.2 0.1 0" size="0.6 0.6 0.02" material="table_mat" friction="{spec.table_friction:.6g} 0.005 0.0001"/>
    <body name="arm_base" pos="0 0 0">
      <geom name="base_column" class="arm_link" type="cylinder" size="0.06 {arm.base_height / 2:.6g}" pos="0 0 {arm.base_height / 2:.6g}"/>
      <body name="link1" pos="0 0 {arm.base_height:.6g}" gravcomp="1">
        {joint(0, "0 0 1")}
        <geom name="shoulder_housing" class="arm_link" type="sphere" size="0.04"/>
        <body name="link2" pos="0 0 0" gravcomp="1">
          {joint(1, "0 1 0")}
          <geom name="upper_arm" class="arm_link" fromto="0 0 0 0 0 {arm.upper_arm:.6g}" size="{link_r}"/>
          <body name="link3" pos="0 0 {arm.upper_arm:.6g}" gravcomp="1">
            {joint(2, "0 1 0")}
            <geom name="forearm" class="arm_link" fromto="0 0 0 0 0 {arm.forearm:.6g}" size="{link_r * 0.9:.6g}"/>
            <body name="link4" pos="0 0 {arm.forearm:.6g}" gravcomp="1">
              {joint(3, "0 1 0")}
              <geom name="wrist_link" class="arm_link" fromto="0 0 0 0 0 {arm.wrist:.6g}" size="{link_r * 0.8:.6g}"/>
              <body name="link5" pos="0 0 {arm.wrist:.6g}" gravcomp="1">
                {joint(4, "0 0 1")}
                <geom name="wrist_roll_housing" class="arm_link" type="sphere" size="0.02"/>
                <body name="finger" pos="0 0 0" gravcomp="1">
                  {joint(5, "1 0 0")}
                  <geom name="finger_link" class="arm_link" fromto="0 0 0 0 0 {arm.finger - r:.6g}" size="{link_r * 0.4:.6g}"/>
                  <geom name="fingertip" type="sphere" pos="0 0 {arm.finger:.6g}" size="{r:.6g}" material="fingertip_mat"
                        contype="1" conaffinity="1" friction="{arm.fingertip_friction:.6g} 0.005 0.0001" density="1000"/>
                  <site name="fingertip_site" pos="0 0 {arm.finger:.6g}" euler="180 0 0" size="0.004" rgba="1 0 0 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="polyflap" pos="{_f(px, py, pz)}" euler="0 0 {pf.yaw_deg:.6g}">
      <freejoint name="polyflap_free"/>
      {flap_geoms}
      <site name="polyflap_site" pos="0 0 0" size="0.004" rgba="0 1 0 1"/>
    </body>
  </worldbody>
  <contact>
    <exclude name="no_base_table" body1="world" body2="arm_base"/>
  </contact>
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""
