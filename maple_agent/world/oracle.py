"""Ground-truth grasps from object geometry: the benchmark's upper bound and the test oracle.

Antipodal by construction: the jaws close across a graspable extent of the object
(its narrow side, a mug's body beside the handle, a dumbbell's bar) at a height where
the pads meet it. A novel object, which no type describes, is cut at the pads' height
and closed on across the narrowest widths of that real cross-section. Reads
``ObjectState`` ground truth, so no perception skill may use it.
"""

from __future__ import annotations

import numpy as np

from maple_agent.types import Grasp6D, Pose
from maple_agent.world.novel import novel_shape, section
from maple_agent.world.scene import MAX_GRASP_EXTENT, TYPES
from maple_agent.world.world import ObjectState

MIN_PAD_HEIGHT = 0.016  # the TCP stays this far above the table so the pads clear it
TOP_MARGIN = 0.025  # default depth of the pads below an object's top
MAX_DEPTH = 0.037  # the Franka hand's palm is 0.045 m behind the TCP: keep it clear of the top
DOWN = np.array([0.0, 0.0, -1.0])
NEAR = 0.5  # m from the base: nearer objects are approached leaning back toward it
# The Franka hand in the TCP frame (z approach, y closing): the palm's half extents and how far
# behind the TCP it starts; each finger's breadth and thickness beside the opening.
PALM_HALF = (0.03, 0.11)
PALM_OFFSET = 0.045
FINGER_HALF_BREADTH = 0.009
FINGER_THICKNESS = 0.012
OPEN_MARGIN = 0.02  # the executor opens this much wider than the grasp
SLIDE_MARGIN = 0.005  # a slid grasp keeps each finger this far inside the object's end
SLIDING_BUILDERS = ("box", "capsule")  # bodies whose cross-section is the same along their length
UPRIGHT_COS = 0.95  # a novel object whose up axis is tilted further lies on its side: pads at mid-height
CLOSING_SEPARATION = np.deg2rad(20.0)  # a novel object's closing directions differ by at least this
MAX_CLOSINGS = 4
CHORD_TOLERANCE = 0.003  # m: a slid novel grasp keeps its chord within this of the best one's


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def grasp_frame(center: np.ndarray, closing: np.ndarray, tilt: float = 0.0) -> Pose:
    """TCP pose closing along ``closing`` (horizontal), approaching from above, tilted by ``tilt``.

    The tilt turns the approach about the closing axis, so the jaws still close across the
    same extent; a positive tilt leans the approach away from the robot base, a negative
    one toward it (better for objects close to the base).
    """
    y = closing - closing @ DOWN * DOWN
    y /= np.linalg.norm(y)
    z = DOWN.copy()
    x = np.cross(y, z)
    rotation = np.column_stack([x, y, z])
    if tilt:
        outward = center[:2] / max(np.linalg.norm(center[:2]), 1e-9)
        sign = 1.0 if x[:2] @ outward >= 0 else -1.0
        rotation = _axis_angle(y, sign * tilt) @ rotation
    return Pose.from_matrix(center, rotation)


def hand_hits(grasp: Grasp6D, other: ObjectState, margin: float = 0.008) -> bool:
    """Whether the open hand at ``grasp`` would touch ``other`` (a footprint circle and a top)."""
    radius = 0.5 * float(np.hypot(*other.dims[:2]))
    top = other.pose.position[2] + other.dims[2]
    local = (np.array([*other.pose.position[:2], 0.0]) - grasp.pose.position) @ grasp.pose.rotation
    x, y = abs(local[0]), abs(local[1])
    palm_z = grasp.pose.position[2] - PALM_OFFSET * grasp.approach[2]  # the palm sits behind the TCP
    if x < PALM_HALF[0] + radius + margin and y < PALM_HALF[1] + radius + margin and top > palm_z - margin:
        return True
    opening = grasp.width / 2 + OPEN_MARGIN / 2
    beside = x < FINGER_HALF_BREADTH + radius + margin
    return bool(beside and y + radius > opening - margin and y - radius < opening + FINGER_THICKNESS + margin)


def _slide_range(obj: ObjectState, along: np.ndarray) -> float:
    """How far a grasp may slide along ``along`` (horizontal) with both fingers on the body."""
    extent = float(np.abs(obj.pose.rotation.T @ along) @ np.asarray(obj.dims))  # the body's length along it
    kind = TYPES[obj.type_name]
    if kind.builder == "capsule":
        extent -= min(obj.dims[:2])  # the rounded ends hold no finger
    return max(0.0, extent / 2 - FINGER_HALF_BREADTH - SLIDE_MARGIN)


def _slides(obj: ObjectState, up_axis: int, along: np.ndarray, slides: int) -> list[float]:
    """Signed shifts (m) along ``along`` for one closing axis, centre first: ``slides``
    even steps each way out to the slide range; only the centre for bodies that are not
    the same along their length (or not lying on their base)."""
    kind = TYPES[obj.type_name]
    if (not slides or kind.round or up_axis != 2 or kind.builder not in SLIDING_BUILDERS
            or kind.grasp_width is not None or any(kind.grasp_offset)):
        return [0.0]
    reach = _slide_range(obj, along)
    steps = [reach * k / slides for k in range(1, slides + 1)] if reach > SLIDE_MARGIN else []
    return [0.0, *(s for step in steps for s in (step, -step))]


def oracle_grasps(
    obj: ObjectState,
    tilt: float = 0.0,
    preferred_closing: np.ndarray | None = None,
    n_round: int = 4,
    neighbours: list[ObjectState] | None = None,
    slides: int = 0,
) -> list[Grasp6D]:
    """Ranked top-down (or tilted) grasps of one object, best first.

    With ``neighbours``, grasps whose open hand would touch one of them go last. With
    ``slides`` > 0, a box's or a capsule's grasps are repeated along its length at
    ``slides`` steps each way, as far as the fingers stay on it (ranked after the centre
    ones): a book can be taken anywhere along its spine, and ground truth with only the
    centre would fail a grasp one finger-width off it.
    """
    if obj.shape_id is not None:
        return _novel_grasps(obj, tilt, preferred_closing, neighbours, slides)
    kind = TYPES[obj.type_name]
    scale = obj.dims[0] / kind.size[0]
    rotation = obj.pose.rotation
    up_axis = int(np.argmax(np.abs(rotation[2, :])))
    height = obj.dims[up_axis]
    offset = np.array([kind.grasp_offset[0] * obj.dims[0], kind.grasp_offset[1] * obj.dims[1], 0.0])
    base_xy = (obj.pose.position + rotation @ offset)[:2]
    table_z = obj.pose.position[2] if up_axis == 2 else 0.0
    if kind.grasp_height is not None:
        z = table_z + kind.grasp_height * height
    else:
        z = table_z + height - min(TOP_MARGIN, 0.5 * height)
    z = max(z, table_z + height - MAX_DEPTH, MIN_PAD_HEIGHT)
    center = np.array([base_xy[0], base_xy[1], z])
    preferred = np.array([0.0, 1.0, 0.0]) if preferred_closing is None else np.asarray(preferred_closing, float)

    if kind.round and up_axis == 2:
        base_angle = np.arctan2(preferred[1], preferred[0])
        # Coarse to fine: 0, 90, ±45, then the 22.5° in-betweens (a half-turn covers all).
        order = [0.0, 90.0, 45.0, -45.0, 22.5, -22.5, 67.5, -67.5]
        angles = base_angle + np.deg2rad(order[: max(1, min(n_round, len(order)))])
        closings = [np.array([np.cos(a), np.sin(a), 0.0]) for a in angles]
        widths = [kind.grasp_extent(0, scale)] * len(closings)
    else:
        axes = sorted((a for a in kind.grasp_axes if a != up_axis), key=lambda a: kind.grasp_extent(a, scale))
        closings = [rotation[:, a] for a in axes]
        widths = [kind.grasp_extent(a, scale) for a in axes]
    # Far objects are easier with the hand leaning out, near ones with it leaning back.
    tilts = [tilt, -tilt] if np.linalg.norm(center[:2]) > NEAR else [-tilt, tilt]
    grasps = []
    placed = [(closing if closing @ preferred >= 0 else -closing, width) for closing, width in zip(closings, widths)]
    placed = [(closing, np.cross(closing, DOWN), width) for closing, width in placed]  # with the way each may slide
    shifted = [(shift, closing, along, width) for closing, along, width in placed
               for shift in _slides(obj, up_axis, along, slides)]
    for shift, closing, along, width in sorted(shifted, key=lambda item: abs(item[0])):  # centres before slid ones
        for signed_tilt in tilts[: 2 if tilt else 1]:
            score = 1.0 - 0.05 * len(grasps)
            pose = grasp_frame(center + shift * along, closing, signed_tilt)
            grasps.append(Grasp6D(pose, width=float(width), score=score))
    others = [o for o in neighbours or () if o.instance_id != obj.instance_id]
    return sorted(grasps, key=lambda g: any(hand_hits(g, o) for o in others))


# -- novel objects: grasps from the real cross-section ----------------------------------------


def _chords(polygon: np.ndarray, closing: np.ndarray, along: np.ndarray,
            ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) along ``closing`` of where each line ``p @ along = t`` crosses a convex polygon."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    sa, sb = (a @ along)[None] - ts[:, None], (b @ along)[None] - ts[:, None]
    crossing = (sa * sb <= 0) & (sa != sb)
    u = np.where(crossing, sa / np.where(crossing, sa - sb, 1.0), 0.0)
    at = (a @ closing)[None] + u * ((b - a) @ closing)[None]
    return np.where(crossing, at, np.inf).min(axis=1), np.where(crossing, at, -np.inf).max(axis=1)


def _closings(polygon: np.ndarray) -> list[np.ndarray]:
    """Unit closing directions normal to the polygon's edges, narrowest width first, spread apart."""
    edges = np.roll(polygon, -1, axis=0) - polygon
    normals = np.column_stack([edges[:, 1], -edges[:, 0]]) / np.linalg.norm(edges, axis=1, keepdims=True)
    widths = np.ptp(polygon @ normals.T, axis=0)
    chosen: list[np.ndarray] = []
    for i in np.argsort(widths):
        if len(chosen) == MAX_CLOSINGS:
            break
        if all(np.arccos(min(1.0, abs(float(normals[i] @ c)))) >= CLOSING_SEPARATION for c in chosen):
            chosen.append(normals[i])
    return chosen


def _antipodal(polygon: np.ndarray, closing: np.ndarray, slides: int) -> list[tuple[np.ndarray, float]]:
    """(centre xy, width) of grasps closing along ``closing``: the longest chord (nearest the
    polygon's middle among equals) first, then with ``slides``, as many each way along the
    object as keep the chord within CHORD_TOLERANCE of it and both fingers on the object."""
    along = np.array([-closing[1], closing[0]])
    span = polygon @ along
    inset = FINGER_HALF_BREADTH + SLIDE_MARGIN
    if span.max() - span.min() <= 2 * inset:
        ts = np.array([0.5 * (span.max() + span.min())])
    else:
        ts = np.linspace(span.min() + inset, span.max() - inset, 41)
    low, high = _chords(polygon, closing, along, ts)
    lengths = high - low
    # one run: a convex body's chords are concave in t
    good = np.flatnonzero(lengths >= lengths.max() - CHORD_TOLERANCE)
    best = int(good[np.argmin(np.abs(ts[good] - polygon.mean(axis=0) @ along))])
    picks = [best]
    for step in range(1, slides + 1):
        for k in (best - round(step * (best - good[0]) / slides), best + round(step * (good[-1] - best) / slides)):
            if k not in picks:
                picks.append(int(k))
    return [(0.5 * (low[k] + high[k]) * closing + ts[k] * along, float(lengths[k])) for k in picks]


def _novel_grasps(
    obj: ObjectState, tilt: float, preferred_closing: np.ndarray | None, neighbours: list[ObjectState] | None,
    slides: int
) -> list[Grasp6D]:
    """Ranked grasps of a novel object across the narrowest widths of its cross-section at the pads."""
    shape = novel_shape(obj.shape_id)
    scale = obj.dims[2] / shape.size[2]
    rotation, position = obj.pose.rotation, obj.pose.position
    parts = [position + scale * part.points @ rotation.T for part in shape.parts]
    every = np.concatenate(parts)
    bottom, top = float(every[:, 2].min()), float(every[:, 2].max())
    upright = rotation[2, 2] >= UPRIGHT_COS
    z = bottom + (shape.grasp_height if upright else 0.5) * (top - bottom)
    z = max(z, top - MAX_DEPTH, MIN_PAD_HEIGHT)
    outline = section(parts, z)
    preferred = np.array([0.0, 1.0, 0.0]) if preferred_closing is None else np.asarray(preferred_closing, float)
    closings = [c for c in _closings(outline) if np.ptp(outline @ c) <= MAX_GRASP_EXTENT] or _closings(outline)[:1]
    tilts = [tilt, -tilt] if np.linalg.norm(outline.mean(axis=0)) > NEAR else [-tilt, tilt]
    placed = []
    for closing in closings:
        closing3 = np.array([closing[0], closing[1], 0.0])
        closing3 = closing3 if closing3 @ preferred >= 0 else -closing3
        placed += [(rank, xy, closing3, width) for rank, (xy, width) in enumerate(_antipodal(outline, closing, slides))]
    grasps = []
    for _, xy, closing3, width in sorted(placed, key=lambda item: item[0]):  # every best chord before any slid one
        for signed_tilt in tilts[: 2 if tilt else 1]:
            pose = grasp_frame(np.array([xy[0], xy[1], z]), closing3, signed_tilt)
            grasps.append(Grasp6D(pose, width=width, score=1.0 - 0.05 * len(grasps)))
    others = [o for o in neighbours or () if o.instance_id != obj.instance_id]
    return sorted(grasps, key=lambda g: any(hand_hits(g, o) for o in others))
