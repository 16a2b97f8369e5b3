"""The second mask source: zero-shot object regions of an RGB-D view, ranked for a query.

No training and no instance ids: the table plane is fitted to the depth image's points,
everything standing above it is cut into connected regions, and regions are split where
depth or colour jumps (two objects overlapping in the image) and re-joined where one
object shows two faces (a bowl's rim and floor, a can's lit top and shaded side). Each
region gets attributes — colour, footprint, height, fill, position on the table — and
``grounding`` ranks the regions for a query. This plays the role Molmo + SAM play in the
paper; ``MaskSource`` is the slot, so SAM, Molmo or an HTTP service can be plugged in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from maple_agent.errors import ToolInputError
from maple_agent.perception.colour_names import LIGHTNESS_WEIGHT, rgb8_to_lab
from maple_agent.perception.grounding import ground, type_posteriors
from maple_agent.perception.presence import PresenceModel
from maple_agent.types import CameraView

ABOVE_TABLE = 0.006  # m: a point this far above the fitted plane belongs to an object
DEPTH_JUMP = 0.015  # m between neighbouring pixels: a boundary
COLOUR_JUMP = 30.0  # ΔE (lightness at half weight) between neighbouring pixels: a boundary
SAME_COLOUR = 16.0  # ΔE between two touching pieces' median colours: one object
ENCLOSED = 0.7  # fraction of a piece's outline on another piece: it is inside it (a bowl's floor)
TOP_FRACTION = 0.85  # of a region's height (95th percentile): its top, for ``top_offset``
MIN_REGION_FRACTION = 3e-4  # of the image; smaller pieces are noise or slivers
FIT_STRIDE = 4  # the table plane is fitted to every 4th row and column's points: three unknowns need few
SLIVER = 0.015  # m: a region whose footprint is narrower is a strip cut off an object (half the thinnest one)


@dataclass(frozen=True)
class Candidate:
    """One candidate mask for a query, best first in a source's list."""

    mask: np.ndarray  # (H, W) bool
    score: float  # the source's calibrated belief that this is the referred object and it is here, in [0, 1]
    label: str = ""  # what the source calls it, for logs


@runtime_checkable
class MaskSource(Protocol):
    """Anything that proposes ranked masks for a query on a view (this module, SAM, Molmo, HTTP)."""

    name: str

    def propose(self, view: CameraView, query: str) -> list[Candidate]:
        """Candidates best first; an empty list when nothing fits. A source whose scores are
        calibrated probabilities says below which best score the referent is absent by a
        ``presence_threshold`` attribute."""
        ...


@dataclass(frozen=True)
class Region:
    """One object-like region and what can be measured of it without knowing what it is."""

    mask: np.ndarray  # (H, W) bool
    rgb: np.ndarray  # (N, 3) uint8 pixels of its upper half (its lit top, mostly)
    centre: np.ndarray  # (3,) world, median of its points (m)
    height: float  # m above the table (95th percentile)
    long_side: float  # m, footprint's minimum-area rectangle
    short_side: float
    fill: float  # region pixels / their minimum-area rectangle in the image (circle ≈ 0.79, box ≈ 1)
    centre_drop: float = 0.0  # how far its middle sits below its top, as a fraction of its height (a cup ≈ 0.9)
    # how far its top sits from its footprint's middle, as a fraction of half its length (a wedge ≈ 0.8)
    top_offset: float = 0.0


def table_heights(view: CameraView) -> np.ndarray:
    """Height (m) of every pixel's point above the table plane fitted to the depth image
    (least squares on points near the median height, refined twice; NaN where depth is
    invalid); fitted once per view (read-only)."""
    return view.derived("table_heights", _fit_table_heights)


def _fit_table_heights(view: CameraView) -> np.ndarray:
    points = view.point_cloud()
    valid = np.isfinite(view.depth) & (view.depth > 0)
    if valid.sum() < 100:
        raise ToolInputError("the depth image has too few valid pixels to find the table")
    xyz = points[::FIT_STRIDE, ::FIT_STRIDE][valid[::FIT_STRIDE, ::FIT_STRIDE]]
    design = np.column_stack([xyz[:, 0], xyz[:, 1], np.ones(len(xyz))])
    near = np.abs(xyz[:, 2] - np.median(xyz[:, 2])) < 0.01
    for _ in range(3):  # normal equations: three unknowns, so a 3×3 solve instead of an SVD
        chosen = design[near]
        plane = np.linalg.solve(chosen.T @ chosen, chosen.T @ xyz[near, 2])
        near = np.abs(xyz[:, 2] - design @ plane) < 0.004
    with np.errstate(invalid="ignore"):
        heights = points[..., 2] - (plane[0] * points[..., 0] + plane[1] * points[..., 1] + plane[2])
    heights[~valid] = np.nan
    return heights


def _jumps(values: np.ndarray, threshold: float, distance=lambda d: np.abs(d)) -> np.ndarray:
    """Pixels that differ from a 4-neighbour by more than ``threshold``."""
    edge = np.zeros(values.shape[:2], bool)
    for axis in (0, 1):
        step = distance(np.diff(values, axis=axis)) > threshold
        if axis == 0:
            edge[1:] |= step
            edge[:-1] |= step
        else:
            edge[:, 1:] |= step
            edge[:, :-1] |= step
    return edge


def _colour_step(d: np.ndarray) -> np.ndarray:
    return np.sqrt((LIGHTNESS_WEIGHT * d[..., 0]) ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2)


class _Pieces:
    """Union-find over the pieces left after cutting at the jumps."""

    def __init__(self, n: int) -> None:
        self.parent = list(range(n))

    def find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def join(self, i: int, j: int) -> None:
        self.parent[self.find(i)] = self.find(j)


def _window(top: int, left: int, height: int, width: int, pad: int, shape: tuple[int, ...]) -> tuple[slice, slice]:
    """A box grown by ``pad`` pixels, clipped to the image: where a local operation on a
    piece (a dilation that reaches ``pad``) can see everything it would on the whole image."""
    return (slice(max(top - pad, 0), min(top + height + pad, shape[0])),
            slice(max(left - pad, 0), min(left + width + pad, shape[1])))


def _mask_window(mask: np.ndarray, pad: int) -> tuple[slice, slice]:
    """``_window`` around a mask's pixels."""
    left, top, width, height = cv2.boundingRect(np.asarray(mask, bool).view(np.uint8))
    return _window(top, left, height, width, pad, mask.shape)


def segment(view: CameraView) -> np.ndarray:
    """(H, W) int32 labels of object regions (0 = table or background)."""
    heights = table_heights(view)
    foreground = np.nan_to_num(heights, nan=-1.0) > ABOVE_TABLE
    lab = rgb8_to_lab(view.rgb)
    cut = _jumps(np.nan_to_num(view.depth), DEPTH_JUMP) | _jumps(lab, COLOUR_JUMP, _colour_step)
    n, pieces, stats, _ = cv2.connectedComponentsWithStats((foreground & ~cut).astype(np.uint8), connectivity=4)
    min_px = max(4, int(MIN_REGION_FRACTION * foreground.size))
    sizes = stats[:, cv2.CC_STAT_AREA]
    kept = [i for i in range(1, n) if sizes[i] >= min_px]
    box = (cv2.CC_STAT_TOP, cv2.CC_STAT_LEFT, cv2.CC_STAT_HEIGHT, cv2.CC_STAT_WIDTH)
    # 2: the 5×5 dilation's reach
    windows = {i: _window(*(int(stats[i, c]) for c in box), 2, pieces.shape) for i in kept}
    union = _Pieces(n)
    kernel = np.ones((5, 5), np.uint8)
    colours = {i: np.median(lab[windows[i]][pieces[windows[i]] == i], axis=0) for i in kept}
    for i in kept:
        box = windows[i]
        own = pieces[box] == i
        around = (cv2.dilate(own.astype(np.uint8), kernel) > 0) & ~own
        ring = around & foreground[box]
        neighbours = np.bincount(pieces[box][ring], minlength=n)
        outline = max(int(around.sum()), 1)
        for j in kept:
            if j == i or neighbours[j] == 0:
                continue
            enclosed = (neighbours[j] + (ring & cut[box]).sum()) / outline > ENCLOSED and sizes[j] > sizes[i]
            if enclosed or _colour_step(colours[i] - colours[j]) < SAME_COLOUR:
                union.join(i, j)
    roots: dict[int, int] = {}
    relabel = np.zeros(n, np.int32)
    for i in kept:
        relabel[i] = roots.setdefault(union.find(i), len(roots) + 1)
    labels = relabel[pieces]
    for _ in range(3):  # the cut pixels go to the region beside them
        grown = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(labels.dtype)
        fill = (labels == 0) & foreground & (grown > 0)
        labels[fill] = grown[fill]
    return labels.astype(np.int32)


def footprint_rect(points: np.ndarray) -> tuple[tuple[float, float], tuple[float, float], float]:
    """cv2's minimum-area rectangle around points' table positions: centre and sides in
    metres, and the angle (degrees) its first side turns from +x."""
    (cx, cy), (a, b), angle = cv2.minAreaRect(points[:, :2].astype(np.float32) * 1000.0)  # in mm: cv2 rounds
    return (cx / 1000.0, cy / 1000.0), (a / 1000.0, b / 1000.0), float(angle)


def footprint_sides(points: np.ndarray) -> tuple[float, float]:
    """Long and short side (m) of the minimum-area rectangle around points' table positions."""
    _, (a, b), _ = footprint_rect(points)
    return float(max(a, b)), float(min(a, b))


def _percentile(values: np.ndarray, q: float) -> float:
    """``np.nanpercentile(values, q)`` (linear) of a 1-D array without its ~50 µs of overhead,
    which is most of the cost on a region's few hundred pixels (it takes five)."""
    values = values[np.isfinite(values)]
    if not len(values):
        return float("nan")
    position = q / 100.0 * (len(values) - 1)
    low = int(position)
    high = min(low + 1, len(values) - 1)
    part = np.partition(values, (low, high))
    return float(part[low] + (part[high] - part[low]) * (position - low))


def centre_drop(mask: np.ndarray, heights: np.ndarray) -> float:
    """1 − the median height of a region's inner half (the pixels at least half as far from
    its outline as its deepest one) over its top (95th percentile): 0 for a lid or a flat
    top, ≈ 0.03 for a dome, ≈ 0.9 for an open cup whose floor the camera sees."""
    depth_in = cv2.distanceTransform(np.asarray(mask, np.uint8), cv2.DIST_L2, 3)
    inner = mask & (depth_in >= 0.5 * depth_in.max())
    top = _percentile(heights[mask], 95)
    if not np.isfinite(top) or top <= 0 or not inner.any():
        return 0.0
    return float(np.clip(1.0 - _percentile(heights[inner], 50) / top, 0.0, 1.0))


def top_offset(points: np.ndarray, heights: np.ndarray) -> tuple[np.ndarray, float]:
    """Where a region's top (its points at least ``TOP_FRACTION`` of its height) sits on the
    table: the vector (m) from its footprint's centre to the top's, and its length over half
    the footprint's long side. A wedge's ridge runs along its edge (≈ 0.8); every other
    catalog type's top is near its middle (< 0.3), tall ones seen in perspective included,
    since both are taken from the points, not the pixels."""
    (cx, cy), (a, b), _ = footprint_rect(points)
    high = heights >= TOP_FRACTION * _percentile(heights, 95)
    if not high.any():
        return np.zeros(2), 0.0
    offset = points[high, :2].mean(axis=0) - (cx, cy)
    return offset, float(np.linalg.norm(offset) / max(0.5 * max(a, b), 1e-9))


def describe_region(view: CameraView, mask: np.ndarray, heights: np.ndarray, points: np.ndarray) -> Region:
    """Measure one region: colour of its upper half, footprint and height, fill in the image."""
    # 1: a zero border, so the distance transform sees the outline it would on the whole image
    box = _mask_window(mask, 1)
    local, heights, points = mask[box], heights[box], points[box]
    h = heights[local]
    upper = local & (heights >= _percentile(h, 50))
    long_side, short_side = footprint_sides(points[local])
    vs, us = np.nonzero(local)
    (_, _), (ia, ib), _ = cv2.minAreaRect(np.column_stack([us, vs]).astype(np.float32))
    rgb = view.rgb[box]
    return Region(
        mask=mask,
        rgb=rgb[upper] if upper.sum() >= 3 else rgb[local],
        centre=np.median(points[local], axis=0),
        height=_percentile(h, 95),
        long_side=long_side,
        short_side=short_side,
        fill=float(min(local.sum() / max((ia + 1) * (ib + 1), 1.0), 1.0)),
        centre_drop=centre_drop(local, heights),
        top_offset=top_offset(points[local], h)[1],
    )


def looks_like(view: CameraView, mask: np.ndarray) -> str | None:
    """The catalog type a given mask's region (a network's, say) most resembles by its
    geometry alone, the way ``grounding`` reads the source's own regions; None when too
    little of it stands above the table to measure."""
    heights = table_heights(view)
    # the object, not the table it bleeds onto
    mask = (np.asarray(mask) > 0.5) & (np.nan_to_num(heights, nan=-1.0) > ABOVE_TABLE)
    if mask.sum() < 3:
        return None
    region = describe_region(view, mask, heights, view.point_cloud())
    types, posterior, _ = type_posteriors([region])
    return types[int(np.argmax(posterior[0]))]


def absorb_slivers(labels: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Join each region narrower than ``SLIVER`` on the table (a lit or shaded strip the
    colour cut split off) to the touching region it shares most outline with."""
    labels = labels.copy()
    kernel = np.ones((3, 3), np.uint8)
    for k in range(1, int(labels.max()) + 1):
        box = _mask_window(labels == k, 1)  # 1: the 3×3 dilation's reach
        own = labels[box] == k
        if own.sum() < 3:
            continue
        if footprint_sides(points[box][own])[1] >= SLIVER:
            continue
        touching = labels[box][(cv2.dilate(own.astype(np.uint8), kernel) > 0) & ~own]
        touching = touching[(touching > 0) & (touching != k)]
        if touching.size:
            labels[box][own] = np.bincount(touching).argmax()
    return labels


def regions(view: CameraView) -> list[Region]:
    """Every object region of the view with its attributes."""
    heights = table_heights(view)
    points = view.point_cloud()
    labels = absorb_slivers(segment(view), points)
    return [describe_region(view, labels == k, heights, points)
            for k in range(1, int(labels.max()) + 1) if (labels == k).any()]


class ProposalSource:
    """The built-in ``MaskSource``: segment the view, measure the regions, ground the query;
    each candidate's score is the presence model's probability that it is the referent."""

    name = "proposals"

    def __init__(self, presence: PresenceModel | None = None) -> None:
        self._presence = presence

    @property
    def presence(self) -> PresenceModel:
        if self._presence is None:
            self._presence = PresenceModel.load()
        return self._presence

    @property
    def presence_threshold(self) -> float:
        """Below this best score the referent is taken to be absent (a source without the
        attribute never says so)."""
        return self.presence.threshold

    def propose(self, view: CameraView, query: str) -> list[Candidate]:
        found = regions(view)
        grounded = ground(query, found)
        if not grounded.ranked:
            return []
        probability = self.presence.probability(grounded.misfit)
        return [Candidate(found[i].mask, float(probability[i]), label) for i, _, label in grounded.ranked]
