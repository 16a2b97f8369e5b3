"""Objects no rule knows: shapes generated from a seed, never trained on and in no table.

``novel_shape(shape_id)`` is a pure function of its id: an extruded random convex polygon
(tapered), a superellipsoid cut flat top and bottom, or a compound of a base and a smaller
cap. Every shape is drawn with its narrow side small enough for the hand at the largest
size and its bounding box about as big as a mid-sized catalog type, so that "small" and
"large" mean the same for every novel object. Each part is convex and listed by points
whose hull it is (MuJoCo collides meshes by their hull too), so the oracle can cut the
real cross-section at any height (``section``) instead of trusting a bounding box.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from maple_agent.errors import ToolInputError

KINDS = ("prism", "superquadric", "compound")
NOMINAL_EXTENT = 0.058  # m: the geometric mean of a shape's extents at scale 1
NARROW_SIDE = (0.036, 0.054)  # m at scale 1: at scale 1.2 the narrow side still fits MAX_GRASP_EXTENT
LONG_SIDE_MAX = 0.085
HEIGHT = (0.03, 0.09)
MAX_SLENDERNESS = 1.8  # height over the narrow side: taller shapes tip when a finger brushes them
MAX_CAP_HEIGHT = 0.03  # a compound's cap stays low enough for the pads to reach the base below it
SHAPE_STREAM = 20  # the generator's own seed stream: shape ids never share draws with layouts
ROUND_SEGMENTS = 24


@dataclass(frozen=True, eq=False)
class Part:
    """One convex piece at scale 1: a MuJoCo primitive or a mesh, and the points it is the hull of.

    ``size`` is the primitive's MuJoCo size (half extents, radius and half height, radius);
    a mesh has its vertices in ``points``.
    """

    primitive: str  # "mesh", "box", "cylinder" or "sphere"
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    points: np.ndarray  # (M, 3) in the body frame


@dataclass(frozen=True, eq=False)
class NovelShape:
    """A generated shape at scale 1: base at z = 0, footprint centred on the body origin.

    ``size`` is the full extent (x, y, z); ``grasp_height`` is where the pads go as a
    fraction of the height, where the shape's sides are steepest.
    """

    shape_id: int
    kind: str
    parts: tuple[Part, ...]
    size: tuple[float, float, float]
    grasp_height: float


_HULL_DIRECTIONS = np.stack([np.cos(a := np.linspace(0.0, 2 * np.pi, 256, endpoint=False)), np.sin(a)], axis=1)


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """The corners of the convex hull of (N, 2) points, counter-clockwise.

    They are the points furthest out in 256 directions, in the directions' order, so a
    corner that turns by less than 1.4 degrees can be missed: far below what a finger feels.
    """
    pts = np.asarray(points, float)
    if not len(pts):
        return np.zeros((0, 2))
    corners = np.argmax(_HULL_DIRECTIONS @ pts.T, axis=1)
    corners = corners[corners != np.roll(corners, 1)] if (corners != corners[0]).any() else corners[:1]
    return pts[corners]


def slice_hull(points: np.ndarray, z: float) -> np.ndarray:
    """The (N, 2) cross-section at height ``z`` of the convex hull of (M, 3) ``points``; empty if it misses.

    The section of a hull is the hull of where the segments between its points cross the plane.
    """
    below, above = points[points[:, 2] <= z], points[points[:, 2] >= z]
    if not len(below) or not len(above):
        return np.zeros((0, 2))
    a, b = below[:, None, :], above[None, :, :]
    dz = b[..., 2] - a[..., 2]
    t = np.where(dz > 1e-12, (z - a[..., 2]) / np.where(dz > 1e-12, dz, 1.0), 0.0)
    crossing = a[..., :2] + t[..., None] * (b[..., :2] - a[..., :2])
    return convex_hull_2d(crossing.reshape(-1, 2))


def section(parts_points: list[np.ndarray], z: float) -> np.ndarray:
    """The outer outline (hull) at height ``z`` of several convex parts, as (N, 2) counter-clockwise."""
    cuts = [slice_hull(p, z) for p in parts_points]
    cuts = [c for c in cuts if len(c)]
    return convex_hull_2d(np.concatenate(cuts)) if cuts else np.zeros((0, 2))


def _extents(rng: np.random.Generator) -> tuple[float, float, float]:
    """(narrow, long, height) at scale 1, with a bounding box of about NOMINAL_EXTENT cubed."""
    narrow = rng.uniform(*NARROW_SIDE)
    long = min(narrow * rng.uniform(1.0, 1.8), LONG_SIDE_MAX)
    height = np.clip(NOMINAL_EXTENT**3 / (narrow * long), HEIGHT[0], min(HEIGHT[1], MAX_SLENDERNESS * narrow))
    return float(narrow), float(long), float(height)


def _fit_box(points: np.ndarray, size: tuple[float, float, float]) -> np.ndarray:
    """``points`` stretched axis by axis to fill ``size``, footprint centred, base at z = 0."""
    low, high = points.min(axis=0), points.max(axis=0)
    unit = (points - (low + high) / 2) / (high - low)
    return unit * np.asarray(size) + np.array([0.0, 0.0, size[2] / 2])


def _mesh(points: np.ndarray) -> Part:
    return Part("mesh", (), (0.0, 0.0, 0.0), points)


def _polygon(rng: np.random.Generator) -> np.ndarray:
    """5-9 points on the unit circle, no two closer than 0.35 rad: always a convex polygon."""
    n = int(rng.integers(5, 10))
    while True:
        angles = np.sort(rng.uniform(0.0, 2 * np.pi, n))
        gaps = np.diff(np.append(angles, angles[0] + 2 * np.pi))
        if gaps.min() >= 0.35:
            return np.column_stack([np.cos(angles), np.sin(angles)])


# Each kind's builder returns its parts and the pad height (m at scale 1).
def _prism(rng: np.random.Generator, size: tuple[float, float, float]) -> tuple[tuple[Part, ...], float]:
    polygon = _polygon(rng)
    taper = rng.uniform(0.7, 1.0)  # the top polygon's scale
    points = np.concatenate([np.column_stack([polygon, np.zeros(len(polygon))]),
                             np.column_stack([taper * polygon, np.ones(len(polygon))])])
    return (_mesh(_fit_box(points, size)),), size[2] - min(0.025, 0.5 * size[2])  # just below the top, as a box


def _signed_power(value: np.ndarray, exponent: float) -> np.ndarray:
    return np.sign(value) * np.abs(value) ** exponent


def _superquadric(rng: np.random.Generator, size: tuple[float, float, float]) -> tuple[tuple[Part, ...], float]:
    """A superellipsoid: squarish to pointed across (e2), flat-sided up its height (e1 small)."""
    e1, e2 = rng.uniform(0.2, 0.5), rng.uniform(0.3, 1.3)
    eta = np.linspace(-np.pi / 2, np.pi / 2, 13)[1:-1]  # no poles: the first and last rings are flat faces
    omega = np.linspace(-np.pi, np.pi, ROUND_SEGMENTS, endpoint=False)
    eta, omega = np.meshgrid(eta, omega)
    ring = _signed_power(np.cos(eta), e1)
    points = np.column_stack([(ring * _signed_power(np.cos(omega), e2)).ravel(),
                              (ring * _signed_power(np.sin(omega), e2)).ravel(),
                              _signed_power(np.sin(eta), e1).ravel()])
    return (_mesh(_fit_box(points, size)),), 0.5 * size[2]


def _floats(values) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def _box_part(half, pos) -> Part:
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half + pos
    return Part("box", _floats(half), _floats(pos), corners)


def _cylinder_part(radius: float, half_height: float, pos) -> Part:
    angles = np.linspace(0.0, 2 * np.pi, ROUND_SEGMENTS, endpoint=False)
    circle = np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])
    rings = [np.column_stack([circle, np.full(len(circle), z)]) for z in (-half_height, half_height)]
    return Part("cylinder", _floats((radius, half_height)), _floats(pos), np.concatenate(rings) + pos)


def _sphere_part(radius: float, pos) -> Part:
    lat, lon = np.meshgrid(np.linspace(-np.pi / 2, np.pi / 2, 9),
                           np.linspace(0.0, 2 * np.pi, ROUND_SEGMENTS, endpoint=False))
    unit = np.column_stack([(np.cos(lat) * np.cos(lon)).ravel(), (np.cos(lat) * np.sin(lon)).ravel(),
                            np.sin(lat).ravel()])
    return Part("sphere", _floats((radius,)), _floats(pos), radius * unit + pos)


def _compound(rng: np.random.Generator, size: tuple[float, float, float]) -> tuple[tuple[Part, ...], float]:
    """A box or cylinder base with a smaller box, cylinder or dome on it, inside its footprint."""
    narrow, long, height = size
    base_height = height - min(MAX_CAP_HEIGHT, height * rng.uniform(0.25, 0.45))
    if rng.random() < 0.5:
        base = _box_part((narrow / 2, long / 2, base_height / 2), (0.0, 0.0, base_height / 2))
        room = np.array([narrow, long]) / 2
    else:
        base = _cylinder_part(narrow / 2, base_height / 2, (0.0, 0.0, base_height / 2))
        room = np.array([narrow, narrow]) / 2 / np.sqrt(2)  # the square inside the circle
    cap_kind = ("box", "cylinder", "sphere")[rng.integers(3)]
    half = room * rng.uniform(0.45, 0.7)  # the cap's half footprint
    cap_height = height - base_height
    if cap_kind != "box":
        half = np.full(2, half.min())
    if cap_kind == "sphere":
        cap_height = min(cap_height, half[0])  # no higher than its radius, so the dome sits on the base
    centre = (room - half) * rng.uniform(-1.0, 1.0, 2)
    if cap_kind == "box":
        cap = _box_part((half[0], half[1], cap_height / 2), (centre[0], centre[1], base_height + cap_height / 2))
    elif cap_kind == "cylinder":
        cap = _cylinder_part(half[0], cap_height / 2, (centre[0], centre[1], base_height + cap_height / 2))
    else:  # a dome: the sphere's lower part sinks into the base
        cap = _sphere_part(half[0], (centre[0], centre[1], base_height + cap_height - half[0]))
    return (base, cap), 0.6 * base_height


_KIND_BUILDERS = {"prism": _prism, "superquadric": _superquadric, "compound": _compound}


@lru_cache(maxsize=4096)
def novel_shape(shape_id: int) -> NovelShape:
    """The shape of ``shape_id`` (a non-negative integer); the same id always gives the same shape."""
    if not isinstance(shape_id, (int, np.integer)) or isinstance(shape_id, bool) or shape_id < 0:
        raise ToolInputError(f"a novel shape id must be a non-negative integer, got {shape_id!r}")
    rng = np.random.default_rng([SHAPE_STREAM, int(shape_id)])
    kind = KINDS[rng.integers(len(KINDS))]
    parts, grasp_z = _KIND_BUILDERS[kind](rng, _extents(rng))
    points = np.concatenate([p.points for p in parts])
    extent = points.max(axis=0) - points.min(axis=0)
    return NovelShape(int(shape_id), kind, parts, (float(extent[0]), float(extent[1]), float(extent[2])),
                      float(grasp_z / extent[2]))
