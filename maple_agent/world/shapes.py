"""Procedural object geometry: each shape kind adds its geoms to an MjSpec body.

Objects are built from primitives and from meshes generated here (solids of revolution,
prisms; the novel family's from ``world.novel``), so the catalog needs no asset files. MuJoCo
collides meshes by their convex hull, which is what a parallel-jaw grasp from outside touches
anyway.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import mujoco
import numpy as np

from maple_agent.world.novel import NovelShape

# Objects collide with the table, each other and the robot (robot geoms: contype 2, conaffinity 1).
OBJECT_CONTYPE = 1
OBJECT_CONAFFINITY = 3
OBJECT_FRICTION = (1.0, 0.02, 0.002)
OBJECT_SOLREF = (0.004, 1.0)
MATTE = "matte"  # low-specular material (added by the world): no highlights to mistake for colour
OBJECT_DENSITY = 400.0  # kg/m^3: light household objects, 30-300 g at these sizes


def revolve(profile: Sequence[tuple[float, float]], segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of the solid swept by a closed (radius, z) profile about z."""
    profile = np.asarray(profile, dtype=float)
    angles = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    rings = [np.stack([r * np.cos(angles), r * np.sin(angles), np.full(segments, z)], axis=1) for r, z in profile]
    vertices = np.concatenate(rings)
    faces = []
    n_rings = len(profile)
    for ring in range(n_rings):
        nxt = (ring + 1) % n_rings
        for k in range(segments):
            a, b = ring * segments + k, ring * segments + (k + 1) % segments
            c, d = nxt * segments + (k + 1) % segments, nxt * segments + k
            faces += [(a, b, c), (a, c, d)]
    return vertices, np.asarray(faces)


def prism(polygon: Sequence[tuple[float, float]], height: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of a convex polygon (x, y) extruded from z=0 to z=height."""
    polygon = np.asarray(polygon, dtype=float)
    n = len(polygon)
    bottom = np.column_stack([polygon, np.zeros(n)])
    top = np.column_stack([polygon, np.full(n, height)])
    vertices = np.concatenate([bottom, top])
    faces = [(0, k + 1, k) for k in range(1, n - 1)] + [(n, n + k, n + k + 1) for k in range(1, n - 1)]
    for k in range(n):
        j = (k + 1) % n
        faces += [(k, j, n + j), (k, n + j, n + k)]
    return vertices, np.asarray(faces)


class BodyBuilder:
    """Adds geoms of one colour to one object body, naming meshes uniquely in the spec."""

    def __init__(self, spec: mujoco.MjSpec, body: mujoco._specs.MjsBody, rgba: Sequence[float]) -> None:
        self.spec, self.body, self.rgba = spec, body, list(rgba)

    def _geom(self, kind: mujoco.mjtGeom, **attrs) -> None:
        geom = self.body.add_geom(
            type=kind,
            rgba=self.rgba,
            contype=OBJECT_CONTYPE,
            conaffinity=OBJECT_CONAFFINITY,
            friction=list(OBJECT_FRICTION),
            solref=list(OBJECT_SOLREF),
            condim=4,
            density=OBJECT_DENSITY,
            material=MATTE,
        )
        for key, value in attrs.items():
            setattr(geom, key, value)

    def box(self, half: Sequence[float], pos: Sequence[float] = (0, 0, 0), quat=(1, 0, 0, 0)) -> None:
        self._geom(mujoco.mjtGeom.mjGEOM_BOX, size=list(half), pos=list(pos), quat=list(quat))

    def cylinder(self, radius: float, half_height: float, pos: Sequence[float] = (0, 0, 0), quat=(1, 0, 0, 0)) -> None:
        self._geom(mujoco.mjtGeom.mjGEOM_CYLINDER, size=[radius, half_height, 0], pos=list(pos), quat=list(quat))

    def sphere(self, radius: float, pos: Sequence[float] = (0, 0, 0)) -> None:
        self._geom(mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], pos=list(pos))

    def capsule(self, radius: float, half_length: float, pos: Sequence[float] = (0, 0, 0), quat=(1, 0, 0, 0)) -> None:
        self._geom(mujoco.mjtGeom.mjGEOM_CAPSULE, size=[radius, half_length, 0], pos=list(pos), quat=list(quat))

    def mesh(self, vertices: np.ndarray, faces: np.ndarray | None = None, pos: Sequence[float] = (0, 0, 0)) -> None:
        """A mesh geom; without ``faces`` MuJoCo draws the vertices' convex hull."""
        name = f"{self.body.name}_mesh{len(self.body.geoms)}"
        mesh = self.spec.add_mesh(name=name)
        mesh.uservert = vertices.astype(float).ravel().tolist()
        if faces is not None:
            mesh.userface = faces.astype(int).ravel().tolist()
        self._geom(mujoco.mjtGeom.mjGEOM_MESH, meshname=name, pos=list(pos))


# Each builder places the object with its base at z = 0 of the body frame, upright.
# ``size`` is the object's full extent (x, y, z) in metres.
_Y_TO_X = (np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0)  # rotates a z-aligned primitive onto x


def _box(b: BodyBuilder, size) -> None:
    b.box([s / 2 for s in size], pos=(0, 0, size[2] / 2))


def _cylinder(b: BodyBuilder, size) -> None:
    b.cylinder(size[0] / 2, size[2] / 2, pos=(0, 0, size[2] / 2))


def _sphere(b: BodyBuilder, size) -> None:
    b.sphere(size[0] / 2, pos=(0, 0, size[0] / 2))


def _jar(b: BodyBuilder, size) -> None:
    r, h = size[0] / 2, size[2]
    b.cylinder(r, 0.42 * h, pos=(0, 0, 0.42 * h))
    b.cylinder(0.85 * r, 0.08 * h, pos=(0, 0, 0.92 * h))


def _mug(b: BodyBuilder, size) -> None:
    r, h = size[1] / 2, size[2]
    b.mesh(*revolve([(0.0, 0.0), (r, 0.0), (r, h), (0.8 * r, h), (0.8 * r, 0.12 * h), (0.0, 0.12 * h)]))
    handle_x = r + 0.012
    b.capsule(0.005, 0.3 * h, pos=(handle_x, 0, 0.5 * h))
    b.capsule(0.005, 0.006, pos=(r + 0.004, 0, 0.78 * h), quat=_Y_TO_X)
    b.capsule(0.005, 0.006, pos=(r + 0.004, 0, 0.22 * h), quat=_Y_TO_X)


def _cup(b: BodyBuilder, size) -> None:
    r_top, h = size[0] / 2, size[2]
    r_bot = 0.75 * r_top
    b.mesh(*revolve([(0.0, 0.0), (r_bot, 0.0), (r_top, h), (0.85 * r_top, h), (0.8 * r_bot, 0.1 * h), (0.0, 0.1 * h)]))


def _bottle(b: BodyBuilder, size) -> None:
    r, h = size[0] / 2, size[2]
    b.cylinder(r, 0.33 * h, pos=(0, 0, 0.33 * h))
    b.mesh(*revolve([(0.0, 0.66 * h), (r, 0.66 * h), (0.4 * r, 0.85 * h), (0.0, 0.85 * h)]))
    b.cylinder(0.4 * r, 0.075 * h, pos=(0, 0, 0.925 * h))


def _flask(b: BodyBuilder, size) -> None:
    r, h = size[0] / 2, size[2]
    b.mesh(*revolve([(0.0, 0.0), (r, 0.0), (0.35 * r, 0.75 * h), (0.0, 0.75 * h)]))
    b.cylinder(0.35 * r, 0.125 * h, pos=(0, 0, 0.875 * h))


def _bowl(b: BodyBuilder, size) -> None:
    r, h = size[0] / 2, size[2]
    outer = [(0.5 * r, 0.0), (0.85 * r, 0.25 * h), (r, 0.7 * h), (r, h)]
    inner = [(0.88 * r, h), (0.85 * r, 0.7 * h), (0.7 * r, 0.35 * h), (0.0, 0.2 * h)]
    b.mesh(*revolve([(0.0, 0.0), *outer, *inner]))


def _cone(b: BodyBuilder, size) -> None:
    b.mesh(*revolve([(0.0, 0.0), (size[0] / 2, 0.0), (0.0, size[2])]))


def _pyramid(b: BodyBuilder, size) -> None:
    b.mesh(*revolve([(0.0, 0.0), (size[0] / 2, 0.0), (0.0, size[2])], segments=4))


def _hexagon(b: BodyBuilder, size) -> None:
    b.mesh(*revolve([(0.0, 0.0), (size[0] / 2, 0.0), (size[0] / 2, size[2]), (0.0, size[2])], segments=6))


def _wedge(b: BodyBuilder, size) -> None:
    x, y, z = size
    vertices, faces = prism([(-x / 2, 0.0), (x / 2, 0.0), (-x / 2, z)], y)
    # The prism is extruded along z; turn it so the extrusion runs along y and the triangle stands up.
    vertices = vertices[:, [0, 2, 1]] - np.array([0.0, y / 2, 0.0])
    b.mesh(vertices, faces[:, ::-1])


def _capsule(b: BodyBuilder, size) -> None:
    r = size[1] / 2
    b.capsule(r, size[0] / 2 - r, pos=(0, 0, r), quat=_Y_TO_X)


def _dumbbell(b: BodyBuilder, size) -> None:
    r_end = size[2] / 2
    b.capsule(0.011, size[0] / 2 - r_end, pos=(0, 0, r_end), quat=_Y_TO_X)
    for side in (-1, 1):
        b.sphere(r_end, pos=(side * (size[0] / 2 - r_end), 0, r_end))


def _plate(b: BodyBuilder, size) -> None:
    r, h = size[0] / 2, size[2]
    b.mesh(*revolve([(0.0, 0.0), (0.7 * r, 0.0), (r, h), (0.0, h)], segments=32))


BUILDERS: dict[str, Callable[[BodyBuilder, Sequence[float]], None]] = {
    "box": _box,
    "cylinder": _cylinder,
    "sphere": _sphere,
    "jar": _jar,
    "mug": _mug,
    "cup": _cup,
    "bottle": _bottle,
    "flask": _flask,
    "bowl": _bowl,
    "cone": _cone,
    "pyramid": _pyramid,
    "hexagon": _hexagon,
    "wedge": _wedge,
    "capsule": _capsule,
    "dumbbell": _dumbbell,
    "plate": _plate,
}


def build_novel(b: BodyBuilder, shape: NovelShape, scale: float) -> None:
    """A generated shape (``world.novel``) at ``scale``, part by part."""
    for part in shape.parts:
        size, pos = [scale * s for s in part.size], [scale * p for p in part.pos]
        if part.primitive == "mesh":
            b.mesh(scale * part.points)
        elif part.primitive == "box":
            b.box(size, pos=pos)
        elif part.primitive == "cylinder":
            b.cylinder(size[0], size[1], pos=pos)
        else:
            b.sphere(size[0], pos=pos)
