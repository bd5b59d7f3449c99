"""Polyflaps of any outline: a polygon cut from a sheet and folded once, and named families of them.

A :class:`Polyflap` is the paper's general polyflap: an outline polygon in the
flat sheet (convex or concave), a fold line across it (a point and a
direction, any angle and position), the fold angle, the sheet's thickness,
mass and friction. The fold line must cut the outline into exactly two
pieces: the piece on the right of the fold's direction lies on the table, the
other stands, turned up about the fold by ``fold_angle_deg``.

The body frame is the one of :class:`curio.envs.PolyflapSpec`: on the table at
the middle of the fold's chord through the outline, x across the fold into the
lying piece, y along the fold. Each piece is a prism of the sheet's
thickness; a concave piece is split into convex ones (ear-clipping
triangulation, then neighbouring triangles merged while they stay convex),
each a MuJoCo mesh geom whose mass is the piece's share of the area (MuJoCo
derives its inertia from the mesh).

:func:`sample_polyflaps` draws members of the named :data:`FAMILIES`
("rectangles", "triangles", "trapezoids", "l_shapes"), seeded by the caller's
seed and the family's name.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import zlib
from collections.abc import Callable, Sequence

import numpy as np

from curio._checks import is_int, is_real

__all__ = ["FAMILIES", "Polyflap", "sample_polyflaps"]

Point = tuple[float, float]

_EPS = 1e-9  # m: a vertex closer than this to the fold line lies on it
_MIN_PIECE = 0.02  # m: the least extent of a piece across and along the fold
_MIN_AREA = 4e-4  # m^2: the least area of a piece


def _point(name: str, value: object) -> Point:
    if (not isinstance(value, (tuple, list)) or len(value) != 2
            or not all(is_real(v) and math.isfinite(v) for v in value)):
        raise ValueError(f"Polyflap.{name} must be a point (x, y) of 2 finite numbers (m), got {value!r}")
    return (float(value[0]), float(value[1]))


def _area2(poly: Sequence[Point]) -> float:
    """Twice the signed area (counter-clockwise positive)."""
    return sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(poly, [*poly[1:], poly[0]]))


def _cross(o: Point, a: Point, b: Point) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _segments_cross(p1: Point, p2: Point, q1: Point, q2: Point) -> bool:
    """Whether closed segments p1p2 and q1q2 share a point."""
    d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
    d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and 0 not in (d1, d2, d3, d4):
        return True

    def on(a: Point, b: Point, c: Point, d: float) -> bool:
        return d == 0 and min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(a[1], b[1])

    return on(q1, q2, p1, d1) or on(q1, q2, p2, d2) or on(p1, p2, q1, d3) or on(p1, p2, q2, d4)


def _is_simple(poly: Sequence[Point]) -> bool:
    n = len(poly)
    edges = [(poly[i], poly[(i + 1) % n]) for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbours share a vertex
            if _segments_cross(*edges[i], *edges[j]):
                return False
    return True


def _is_convex(poly: Sequence[Point]) -> bool:
    n = len(poly)
    return all(_cross(poly[i], poly[(i + 1) % n], poly[(i + 2) % n]) >= -1e-15 for i in range(n))


def _clip(poly: Sequence[Point], sign: float, d: np.ndarray, c: np.ndarray) -> list[Point]:
    """The part of ``poly`` with ``sign * (p - c) . n >= 0``, n the right normal of ``d`` (one half-plane)."""
    n = np.array([d[1], -d[0]])
    s = [sign * float(np.dot(np.subtract(p, c), n)) for p in poly]
    out: list[Point] = []
    for i, p in enumerate(poly):
        j = (i + 1) % len(poly)
        if s[i] >= -_EPS:
            out.append(p)
        if (s[i] > _EPS and s[j] < -_EPS) or (s[i] < -_EPS and s[j] > _EPS):
            t = s[i] / (s[i] - s[j])
            q = poly[j]
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    dedup = [p for k, p in enumerate(out) if math.dist(p, out[k - 1]) > _EPS]
    return dedup


def _triangulate(poly: list[Point]) -> list[list[Point]]:
    """Ear-clipping triangulation of a simple counter-clockwise polygon."""
    pts, tris = list(poly), []
    while len(pts) > 3:
        for i in range(len(pts)):
            a, b, c = pts[i - 1], pts[i], pts[(i + 1) % len(pts)]
            if _cross(a, b, c) <= 1e-15:
                continue  # a reflex (or flat) corner is no ear
            if any(_cross(a, b, p) >= 0 and _cross(b, c, p) >= 0 and _cross(c, a, p) >= 0
                   for p in pts if p not in (a, b, c)):
                continue
            tris.append([a, b, c])
            del pts[i]
            break
        else:  # numerically flat remainder
            break
    tris.append(pts)
    return tris


def _convex_pieces(poly: list[Point]) -> list[list[Point]]:
    """A simple counter-clockwise polygon as convex polygons (Hertel-Mehlhorn on an ear-clipping triangulation)."""
    if _is_convex(poly):
        return [poly]
    pieces = _triangulate(poly)
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                a, b = pieces[i], pieces[j]
                for k in range(len(a)):
                    p, q = a[k], a[(k + 1) % len(a)]
                    if q in b and p in b and b[(b.index(q) + 1) % len(b)] == p:
                        # shared edge p->q in a, q->p in b: join a and b along it
                        m = b.index(p)
                        joined = a[: k + 1] + [b[(m + r) % len(b)] for r in range(1, len(b) - 1)] + a[k + 1:]
                        if _is_convex(joined):
                            pieces[i] = joined
                            del pieces[j]
                            merged = True
                            break
                if merged:
                    break
            if merged:
                break
    return pieces


@dataclasses.dataclass(frozen=True)
class Polyflap:
    """A polyflap of any outline, folded once along any line (m, degrees, kg).

    Args:
        outline: the flat sheet's outline, 3 or more vertices (x, y) in m (a
            sequence or an array ``[n, 2]``), in either winding; convex or
            concave, not self-intersecting.
        fold_point: a point (x, y) of the fold line (m, the outline's frame).
        fold_direction_deg: the fold line's direction in the outline's frame
            (degrees from +x); the piece on its right lies on the table.
        fold_angle_deg: angle between the two pieces (degrees, in (20, 160)).
        thickness: sheet thickness (m).
        mass: total mass, spread over the pieces by area (kg).
        friction: sliding friction coefficient (see :class:`PolyflapSpec`).
        position: the fold chord's middle on the table, in the arm's frame (m).
        yaw_deg: rotation about the vertical at ``position`` (degrees).

    Raises:
        ValueError: a malformed field, a self-intersecting or zero-area
            outline, a fold line that does not cut the outline into exactly
            two pieces, or a piece under 0.02 m across or along the fold.

    Examples:
        >>> square = Polyflap(outline=((-0.1, -0.05), (0.1, -0.05), (0.1, 0.05), (-0.1, 0.05)))
        >>> from curio.envs import PolyflapSpec
        >>> [round(v, 9) for v in square.standing_centre_local] == [round(v, 9) for v in PolyflapSpec().standing_centre_local]
        True
        >>> square.standing_half_span, round(square.standing_top, 9)
        (0.05, 0.1)
        >>> Polyflap(outline=((0, 0), (0.1, 0), (0.1, 0.1)), fold_point=(0.5, 0.0))
        Traceback (most recent call last):
        ...
        ValueError: Polyflap fold line must cut the outline into exactly two pieces, got 1 piece(s)
    """

    outline: tuple[Point, ...]
    fold_point: Point = (0.0, 0.0)
    fold_direction_deg: float = 90.0
    fold_angle_deg: float = 90.0
    thickness: float = 0.002
    mass: float = 0.05
    friction: float = 0.5
    position: tuple[float, float, float] = (0.2, 0.2, 0.0)
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        from curio.envs._scene import _friction, _number, _positive

        raw = self.outline.tolist() if isinstance(self.outline, np.ndarray) else self.outline
        if isinstance(raw, (str, bytes)) or not isinstance(raw, (tuple, list)) or len(raw) < 3:
            raise ValueError(f"Polyflap.outline must be 3 or more vertices (x, y) in m, got {raw!r}")
        outline = tuple(_point(f"outline[{i}]", v) for i, v in enumerate(raw))
        if any(math.dist(p, outline[i - 1]) <= _EPS for i, p in enumerate(outline)):
            raise ValueError("Polyflap.outline must not repeat a vertex (two neighbours coincide)")
        if not _is_simple(outline):
            raise ValueError("Polyflap.outline must be a simple polygon: its edges cross")
        if abs(_area2(outline)) / 2 < _MIN_AREA:
            raise ValueError(f"Polyflap.outline must enclose at least {_MIN_AREA:g} m^2, got {abs(_area2(outline)) / 2:.3g}")
        object.__setattr__(self, "outline", outline)
        object.__setattr__(self, "fold_point", _point("fold_point", self.fold_point))
        _number("Polyflap", "fold_direction_deg", self.fold_direction_deg)
        if not 20.0 < _number("Polyflap", "fold_angle_deg", self.fold_angle_deg, "a number in (20, 160) degrees") < 160.0:
            raise ValueError(f"Polyflap.fold_angle_deg must lie in (20, 160) degrees, got {self.fold_angle_deg!r}")
        for name in ("thickness", "mass"):
            _positive("Polyflap", name, getattr(self, name))
        _friction("Polyflap", "friction", self.friction)
        pos = self.position
        if (not isinstance(pos, (tuple, list)) or len(pos) != 3
                or not all(not isinstance(v, bool) and isinstance(v, numbers.Real) and math.isfinite(v) for v in pos)):
            raise ValueError(f"Polyflap.position must be 3 finite numbers (x, y, z in m), got {pos!r}")
        object.__setattr__(self, "position", tuple(float(v) for v in pos))
        _number("Polyflap", "yaw_deg", self.yaw_deg)
        self._cut()  # checks the fold
        lying, standing = self.pieces_local
        for name, piece in (("lying", lying), ("standing", standing)):
            xs, ys = [abs(p[0]) for p in piece], [p[1] for p in piece]
            if max(xs) < _MIN_PIECE or max(ys) - min(ys) < _MIN_PIECE or abs(_area2(piece)) / 2 < _MIN_AREA:
                raise ValueError(
                    f"Polyflap's {name} piece is too thin: it must reach {_MIN_PIECE} m across and along the fold "
                    f"and enclose {_MIN_AREA:g} m^2")
        if self.thickness >= 0.25 * _MIN_PIECE:
            raise ValueError(f"Polyflap.thickness must be under {0.25 * _MIN_PIECE:g} m (a quarter of the least piece)")

    def _cut(self) -> tuple[np.ndarray, np.ndarray]:
        """The fold's unit direction and the chord's middle (outline frame); checks the cut is into two pieces."""
        a = math.radians(self.fold_direction_deg)
        d = np.array([math.cos(a), math.sin(a)])
        c = np.asarray(self.fold_point)
        n = np.array([d[1], -d[0]])
        s = [float(np.dot(np.subtract(p, c), n)) for p in self.outline]
        signs = [1 if v > _EPS else -1 for v in s if abs(v) > _EPS]
        changes = sum(signs[i] != signs[i - 1] for i in range(len(signs))) if signs else 0
        if changes != 2:
            raise ValueError(f"Polyflap fold line must cut the outline into exactly two pieces, got {max(1, changes // 2)} piece(s)")
        # the chord: where the fold line meets the outline's edges
        along = []
        for i, p in enumerate(self.outline):
            q = self.outline[(i + 1) % len(self.outline)]
            si, sj = s[i], s[(i + 1) % len(s)]
            if abs(si) <= _EPS:
                along.append(float(np.dot(np.subtract(p, c), d)))
            elif (si > _EPS and sj < -_EPS) or (si < -_EPS and sj > _EPS):
                t = si / (si - sj)
                along.append(float(np.dot(np.subtract(p, c) + t * np.subtract(q, p), d)))
        return d, c + 0.5 * (min(along) + max(along)) * d

    @property
    def pieces_local(self) -> tuple[tuple[Point, ...], tuple[Point, ...]]:
        """The lying (x >= 0) and standing (x <= 0) pieces, flat, in the body frame, counter-clockwise (m)."""
        d, c = self._cut()
        n = np.array([d[1], -d[0]])
        poly = [(float(np.dot(np.subtract(p, c), n)), float(np.dot(np.subtract(p, c), d))) for p in self.outline]
        if _area2(poly) < 0:
            poly = poly[::-1]
        o = np.zeros(2)
        y = np.array([0.0, 1.0])
        return tuple(_clip(poly, 1.0, y, o)), tuple(_clip(poly, -1.0, y, o))

    def _fold(self, p: Point, outer: float = 0.0) -> tuple[float, float, float]:
        """A flat standing-piece point in 3-D, ``outer`` m out along the standing piece's normal."""
        a = math.radians(self.fold_angle_deg)
        r = -p[0]
        return (r * math.cos(a) - outer * math.sin(a), p[1], r * math.sin(a) + outer * math.cos(a))

    @property
    def standing_centre_local(self) -> tuple[float, float, float]:
        """Centre (of area, at mid-thickness) of the standing piece in the polyflap's frame (m)."""
        piece = self.pieces_local[1]
        a2 = _area2(piece)
        cx = sum((x0 + x1) * (x0 * y1 - x1 * y0) for (x0, y0), (x1, y1) in zip(piece, [*piece[1:], piece[0]])) / (3 * a2)
        cy = sum((y0 + y1) * (x0 * y1 - x1 * y0) for (x0, y0), (x1, y1) in zip(piece, [*piece[1:], piece[0]])) / (3 * a2)
        return self._fold((cx, cy), 0.5 * self.thickness)

    @property
    def standing_normal_local(self) -> tuple[float, float, float]:
        """Unit normal of the standing piece pointing away from the lying piece ("front")."""
        a = math.radians(self.fold_angle_deg)
        return (-math.sin(a), 0.0, math.cos(a))

    @property
    def standing_half_span(self) -> float:
        """Half the standing piece's extent along the fold (m)."""
        ys = [p[1] for p in self.pieces_local[1]]
        return 0.5 * (max(ys) - min(ys))

    @property
    def standing_top(self) -> float:
        """Height of the standing piece's highest point above the table (m, on its inner face)."""
        return max(self._fold(p)[2] for p in self.pieces_local[1])

    def mjcf(self, material: str = "polyflap_mat") -> tuple[str, str]:
        """The mesh assets and the geoms of the pieces (MJCF fragments), geoms named ``lying_flap``, ``standing_flap``
        (and ``lying_flap_1``, ... for the further convex parts of a concave piece)."""
        lying, standing = self.pieces_local
        t = self.thickness
        total = abs(_area2(lying)) + abs(_area2(standing))
        assets, geoms = [], []
        for side, piece in (("lying", lying), ("standing", standing)):
            for k, part in enumerate(_convex_pieces(list(piece))):
                name = f"{side}_flap" + (f"_{k}" if k else "")
                if side == "lying":
                    verts = [(x, y, z) for x, y in part for z in (0.0, t)]
                else:
                    verts = [self._fold(p, z) for p in part for z in (0.0, t)]
                mass = self.mass * abs(_area2(part)) / total
                assets.append(f'<mesh name="{name}_mesh" vertex="{" ".join(f"{v:.9g}" for xyz in verts for v in xyz)}"/>')
                geoms.append(f'<geom name="{name}" type="mesh" mesh="{name}_mesh" material="{material}" mass="{mass:.6g}" '
                             f'friction="{self.friction:.6g} 0.005 0.0001"/>')
        return "\n    ".join(assets), "\n      ".join(geoms)


def _rectangle(rng: np.random.Generator) -> tuple[Point, ...]:
    lying, standing, width = rng.uniform(0.06, 0.14, size=3)
    return ((-standing, -width / 2), (lying, -width / 2), (lying, width / 2), (-standing, width / 2))


def _triangle(rng: np.random.Generator) -> tuple[Point, ...]:
    # a base of the standing piece on x = -standing, apex beyond the fold on the lying side
    lying, standing, base = rng.uniform(0.07, 0.14), rng.uniform(0.06, 0.12), rng.uniform(0.1, 0.16)
    apex = rng.uniform(-0.3, 0.3) * base
    return ((-standing, -base / 2), (lying, apex), (-standing, base / 2))


def _trapezoid(rng: np.random.Generator) -> tuple[Point, ...]:
    lying, standing = rng.uniform(0.06, 0.13, size=2)
    bottom, top = rng.uniform(0.08, 0.16), rng.uniform(0.04, 0.1)
    return ((lying, -bottom / 2), (lying, bottom / 2), (-standing, top / 2), (-standing, -top / 2))


def _l_shape(rng: np.random.Generator) -> tuple[Point, ...]:
    lying, standing, width = rng.uniform(0.07, 0.13), rng.uniform(0.06, 0.12), rng.uniform(0.08, 0.14)
    notch_x, notch_y = rng.uniform(0.35, 0.6) * lying, rng.uniform(0.35, 0.6) * width
    return ((-standing, -width / 2), (lying, -width / 2), (lying, width / 2 - notch_y),
            (lying - notch_x, width / 2 - notch_y), (lying - notch_x, width / 2), (-standing, width / 2))


FAMILIES: dict[str, Callable[[np.random.Generator], tuple[Point, ...]]] = {
    "rectangles": _rectangle,
    "triangles": _triangle,
    "trapezoids": _trapezoid,
    "l_shapes": _l_shape,
}
"""The named families: an outline drawn from a seeded generator, folded across x = 0 (fold along +y)."""


def sample_polyflaps(n: int, family: str = "rectangles", seed: int = 0, *,
                     fold_angle_deg: tuple[float, float] = (70.0, 110.0), **fields: object) -> list[Polyflap]:
    """``n`` members of a named family, the same for the same ``(seed, family)``.

    Each member's outline comes from :data:`FAMILIES`, its fold angle is drawn
    uniformly from ``fold_angle_deg``, and its fold line is turned by up to
    10 degrees; the stream is ``numpy.random.SeedSequence([seed, crc32(family)])``.

    Args:
        n: how many (>= 1).
        family: one of :data:`FAMILIES`.
        seed: the caller's seed (an int >= 0).
        fold_angle_deg: the (low, high) range of fold angles, inside (20, 160).
        **fields: further :class:`Polyflap` fields shared by all members
            (``mass``, ``friction``, ``thickness``, ``position``, ``yaw_deg``).

    Examples:
        >>> flaps = sample_polyflaps(2, family="l_shapes", seed=0)
        >>> len(flaps), len(flaps[0].outline)
        (2, 6)
        >>> sample_polyflaps(2, family="l_shapes", seed=0) == flaps
        True
    """
    if not is_int(n) or n < 1:
        raise ValueError(f"n must be an int >= 1, got {n!r}")
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {sorted(FAMILIES)}, got {family!r}")
    if not is_int(seed) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    lo, hi = fold_angle_deg
    if not (is_real(lo) and is_real(hi) and 20.0 < lo <= hi < 160.0):
        raise ValueError(f"fold_angle_deg must be (low, high) with 20 < low <= high < 160, got {fold_angle_deg!r}")
    unknown = set(fields) - {"mass", "friction", "thickness", "position", "yaw_deg"}
    if unknown:
        raise ValueError(f"fields must be among mass, friction, thickness, position, yaw_deg; got {sorted(unknown)}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(family.encode())]))
    make = FAMILIES[family]
    out = []
    for _ in range(n):
        outline = make(rng)
        turn = float(rng.uniform(-10.0, 10.0))
        angle = float(rng.uniform(lo, hi))
        out.append(Polyflap(outline=tuple((round(x, 4), round(y, 4)) for x, y in outline),
                            fold_direction_deg=round(90.0 + turn, 2), fold_angle_deg=round(angle, 2), **fields))
    return out
