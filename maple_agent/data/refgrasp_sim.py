"""Our RefGraspNet: synthetic (overhead RGB-D, instruction, target mask, grasps) samples.

Each scene is composed here (not by ``sample_scene``) so that targets come with
distractors sharing their type or colour, which makes colours, sizes and relations
necessary to single them out. A scene is settled in MuJoCo, rendered once from the
overhead camera at 320x240 and downsampled to the network's 160x120; every sample is
one (scene, target, expression) with the target's mask and its oracle grasps as image
rectangles and as 6-DoF poses.

test-novel holds only novel objects (``world.novel``, one generated shape each, never in
training): each scene draws a few shapes and its objects share them as other scenes share types.

test-paraphrase is test-seen said again in other words: the same scenes, targets and forms
(the same seeds; forms are drawn apart from words), said in the held-out paraphrases
(``language.paraphrase``), so the drop from test-seen to it is what new phrasing costs.
val-paraphrase is val said again in phrasings of its own (``language.phrasing.VAL``), to
choose settings by.

Seeds: scene ``j`` of shard ``k`` of ``(split, seed)`` is seeded with
``SPLIT_SEED_OFFSET[split] + seed * SEED_STRIDE + k * SHARD_STRIDE + j``; the ranges
never overlap between splits (seed < ``MAX_SEED``) but for a split that says another's
scenes again (``SAYS_AGAIN``), and a shard depends only on its own seeds, so the output is
the same for any number of workers.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import queue
import time
from bisect import bisect_right
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch.utils.data
from tqdm import tqdm

from maple_agent.data.expressions import Expression, refer
from maple_agent.errors import ToolInputError
from maple_agent.language.paraphrase import HELD_OUT
from maple_agent.language.phrasing import TRAIN, VAL, Phrasing
from maple_agent.types import CameraIntrinsics, CameraView, Grasp6D, Pose
from maple_agent.world.oracle import oracle_grasps
from maple_agent.world.scene import (
    COLOURS,
    MAX_SHAPE_ID,
    MIN_GAP,
    NOVEL,
    SIZES,
    WORKSPACE_X,
    WORKSPACE_Y,
    ObjectSpec,
    ObjectType,
    SceneSpec,
    fit_scale,
    object_type,
    types_in_split,
)
from maple_agent.world.world import ObjectState, World

# val-unseen: held-out types of its own (``VAL_UNSEEN_TYPES``), for choosing settings that must
# hold on shapes the network never saw; test-unseen's types are read by nothing but its reports;
# test-novel's objects are of no type at all.
SPLITS = ("train", "val", "val-paraphrase", "val-unseen", "test-seen", "test-paraphrase", "test-unseen", "test-novel")
CATALOG_SPLIT = {"train": "seen", "val": "seen", "val-paraphrase": "seen", "val-unseen": "val-unseen",
                 "test-seen": "seen", "test-paraphrase": "seen",
                 "test-unseen": "unseen", "test-novel": "novel"}
# a split → the split whose scenes and forms it says in other words
SAYS_AGAIN = {"val-paraphrase": "val", "test-paraphrase": "test-seen"}
SPLIT_SEED_OFFSET = {"train": 10**10, "val": 2 * 10**10, "test-seen": 3 * 10**10, "test-unseen": 4 * 10**10,
                     "val-unseen": 5 * 10**10, "test-novel": 6 * 10**10}
SPLIT_SEED_OFFSET |= {split: SPLIT_SEED_OFFSET[same] for split, same in SAYS_AGAIN.items()}
# how a split's forms are said; the others: TRAIN
PHRASINGS: dict[str, Phrasing] = {"val-paraphrase": VAL, "test-paraphrase": HELD_OUT}
SEED_STRIDE = 10**7  # scene seeds per user seed: 10^4 shards of SHARD_STRIDE scenes
SHARD_STRIDE = 1000  # most scenes one shard may use
MAX_SEED = 1000  # seed * SEED_STRIDE stays below the next split's offset
SHARD_SIZE = 256
MAX_SAMPLES = SHARD_SIZE * (SEED_STRIDE // SHARD_STRIDE)

RENDER_SIZE = (320, 240)  # (width, height) rendered
IMAGE_SIZE = (160, 120)  # (width, height) stored, the network's input
MAX_GRASPS = 16
FINGER_WIDTH = 0.02  # m, the rectangle's short side
MIN_MASK_PIXELS = 12  # at 160x120: smaller targets are too occluded or cut off to refer to
TARGETS_PER_SCENE = 3
EXPRESSIONS_PER_TARGET = 2
PLACE_TRIES = 200

# Objects per scene: 1-10, mostly 3-8.
N_OBJECTS = np.arange(1, 11)
N_OBJECTS_P = np.array([0.03, 0.07, 0.13, 0.13, 0.13, 0.13, 0.13, 0.13, 0.07, 0.05])
# How each new object relates to one already chosen: a same-type distractor in another
# colour, a same-colour one of another type, an exact twin (then only size or place tell
# them apart), or anything.
SAME_TYPE, SAME_COLOUR, TWIN = 0.30, 0.20, 0.10
PLATE_PROBABILITY = 0.10  # in scenes of 3 or more; plates are never targets, only anchors and distractors
NOVEL_SHAPES_PER_SCENE = 6  # a novel scene's objects share these shapes as others share types

# An object's identity before placement: its type and, for a novel object, its shape id.
Kind = tuple[ObjectType, int | None]


# -- scene composition ---------------------------------------------------------------------


def scene_seed(split: str, seed: int, shard: int, index: int) -> int:
    """The seed of scene ``index`` of ``shard``: disjoint ranges per split and per dataset seed."""
    return SPLIT_SEED_OFFSET[split] + seed * SEED_STRIDE + shard * SHARD_STRIDE + index


def _pick(rng: np.random.Generator, options: tuple, avoid: object = None):
    """A uniform choice among ``options``, other than ``avoid``."""
    allowed = [o for o in options if o != avoid]
    return allowed[rng.integers(len(allowed))]


def _identities(rng: np.random.Generator, kinds: tuple[Kind, ...], n: int) -> list[tuple[Kind, str]]:
    """(kind, colour) pairs where later objects tend to share a kind or a colour with earlier ones."""
    colours = tuple(c.name for c in COLOURS)
    chosen = [(_pick(rng, kinds), _pick(rng, colours))]
    while len(chosen) < n:
        kind, colour = chosen[rng.integers(len(chosen))]
        roll = rng.random()
        if roll < SAME_TYPE:
            colour = _pick(rng, colours, avoid=colour)
        elif roll < SAME_TYPE + SAME_COLOUR:
            kind = _pick(rng, kinds, avoid=kind)
        elif roll >= SAME_TYPE + SAME_COLOUR + TWIN:
            kind, colour = _pick(rng, kinds), _pick(rng, colours)
        chosen.append((kind, colour))
    return chosen


def _place(rng: np.random.Generator, kind: Kind, colour: str, placed: list[ObjectSpec]) -> ObjectSpec | None:
    """A random pose for one object clear of the others (footprints and gap as in ``sample_scene``)."""
    object_kind, shape_id = kind
    size_label = list(SIZES)[rng.integers(len(SIZES))]
    scale = float(fit_scale(object_kind, SIZES[size_label], shape_id))
    yaw = float(rng.uniform(-np.pi, np.pi))
    for _ in range(PLACE_TRIES):
        x, y = float(rng.uniform(*WORKSPACE_X)), float(rng.uniform(*WORKSPACE_Y))
        candidate = ObjectSpec(object_kind.name, colour, size_label, scale, x, y, yaw, shape_id)
        if all(
            np.hypot(candidate.x - o.x, candidate.y - o.y) > candidate.footprint_radius + o.footprint_radius + MIN_GAP
            for o in placed
        ):
            return candidate
    return None


def compose_scene(split: str, seed: int) -> SceneSpec:
    """A seeded scene of the split's types with attribute-sharing distractors.

    Objects that find no free spot are left out, so a crowded draw may have fewer objects.
    """
    catalog_split = CATALOG_SPLIT[_check_split(split)]
    rng = np.random.default_rng(seed)
    kinds = types_in_split(catalog_split)
    graspable: tuple[Kind, ...] = tuple((k, None) for k in kinds if k.graspable and k is not NOVEL)
    plates: tuple[Kind, ...] = tuple((k, None) for k in kinds if not k.graspable)
    if NOVEL in kinds:
        graspable += tuple((NOVEL, int(s)) for s in rng.integers(MAX_SHAPE_ID, size=NOVEL_SHAPES_PER_SCENE))
    n = int(rng.choice(N_OBJECTS, p=N_OBJECTS_P))
    wanted = []
    if n >= 3 and rng.random() < PLATE_PROBABILITY:  # the big plate goes first, while there is room
        wanted.append((_pick(rng, plates), _pick(rng, tuple(c.name for c in COLOURS))))
    wanted += _identities(rng, graspable, n - len(wanted))
    placed: list[ObjectSpec] = []
    for kind, colour in wanted:
        spec = _place(rng, kind, colour, placed)
        if spec is not None:
            placed.append(spec)
    return SceneSpec(split=catalog_split, seed=int(seed), objects=tuple(placed))


# -- images and ground truth ---------------------------------------------------------------------


def scale_intrinsics(intrinsics: CameraIntrinsics, width: int, height: int) -> CameraIntrinsics:
    """Intrinsics of the same camera resampled to ``width`` x ``height`` (pixel centres kept)."""
    sx, sy = width / intrinsics.width, height / intrinsics.height
    return CameraIntrinsics(
        width=width,
        height=height,
        fx=intrinsics.fx * sx,
        fy=intrinsics.fy * sy,
        cx=(intrinsics.cx + 0.5) * sx - 0.5,
        cy=(intrinsics.cy + 0.5) * sy - 0.5,
    )


def wrap_half_turn(theta: float) -> float:
    """An undirected angle in (-pi/2, pi/2]: a jaw axis and its reverse are the same grasp.

    Angles within 1e-6 rad of -pi/2 go to +pi/2, so rounding (and float32 storage)
    cannot put a vertical axis at the excluded end.
    """
    theta = np.pi / 2 - (np.pi / 2 - theta) % np.pi
    return float(theta + np.pi if theta <= -np.pi / 2 + 1e-6 else theta)


def _object_grasps(obj: ObjectState) -> list[Grasp6D]:
    """Oracle grasps; round objects at 8 closing angles 22.5 degrees apart, boxes and
    capsules also slid along their length (two steps each way)."""
    return oracle_grasps(obj, n_round=8, slides=2)


def grasp_targets(obj: ObjectState, intrinsics: CameraIntrinsics, camera: Pose) -> tuple[np.ndarray, np.ndarray]:
    """(MAX_GRASPS, 5) rectangles [cx, cy, theta, w, h] in pixels and (MAX_GRASPS, 8) world grasps, NaN padded.

    theta is the on-screen angle of the jaw-closing axis, counter-clockwise from +u
    (v points down, hence atan2(-dv, du)); w is the jaw opening projected at the grasp's
    depth and h the finger width there. Grasps that differ only by a half turn are kept once.
    """
    rects = np.full((MAX_GRASPS, 5), np.nan, dtype=np.float32)
    poses = np.full((MAX_GRASPS, 8), np.nan, dtype=np.float32)
    kept: list[tuple[float, np.ndarray]] = []  # (on-screen angle, centre) of each kept grasp
    for grasp in _object_grasps(obj):
        centre, closing = grasp.pose.position, grasp.closing_axis
        points = np.stack([centre, centre - 0.5 * grasp.width * closing, centre + 0.5 * grasp.width * closing])
        in_camera = (points - camera.position) @ camera.rotation
        uv = intrinsics.project(in_camera)
        du, dv = uv[2] - uv[1]
        theta = wrap_half_turn(np.arctan2(-dv, du))
        if len(kept) == MAX_GRASPS or any(abs(wrap_half_turn(theta - t)) < 1e-3 and np.allclose(c, centre, atol=1e-4)
                                          for t, c in kept):
            continue
        row = len(kept)
        kept.append((theta, centre))
        rects[row] = [uv[0, 0], uv[0, 1], theta, np.hypot(du, dv), FINGER_WIDTH * intrinsics.fx / in_camera[0, 2]]
        poses[row] = [*centre, *grasp.pose.quat, grasp.width]
    return rects, poses


@dataclass(frozen=True)
class Frame:
    """One scene's overhead view at the stored resolution."""

    rgb: np.ndarray  # (120, 160, 3) uint8
    depth: np.ndarray  # (120, 160) float16, metres
    instance_ids: np.ndarray  # (120, 160) uint8
    intrinsics: CameraIntrinsics
    camera: Pose


def downsample(view: CameraView, size: tuple[int, int] = IMAGE_SIZE) -> Frame:
    """Area-average the colours; depth and ids take nearest pixels so no value is invented."""
    return Frame(
        rgb=cv2.resize(view.rgb, size, interpolation=cv2.INTER_AREA),
        depth=cv2.resize(view.depth, size, interpolation=cv2.INTER_NEAREST).astype(np.float16),
        instance_ids=cv2.resize(view.instance_ids, size, interpolation=cv2.INTER_NEAREST).astype(np.uint8),
        intrinsics=scale_intrinsics(view.intrinsics, *size),
        camera=view.pose,
    )


def _sample(frame: Frame, objects: list[ObjectState], target: ObjectState, expression: Expression, seed: int) -> dict:
    rects, grasps6d = grasp_targets(target, frame.intrinsics, frame.camera)
    k = frame.intrinsics
    return {
        "rgb": frame.rgb,
        "depth": frame.depth,
        "mask": (frame.instance_ids == target.instance_id).astype(np.uint8),
        "rects": rects,
        "grasps6d": grasps6d,
        "text": expression.text,
        "form": expression.form.to_json(),
        "band": np.int8(expression.band),
        "intrinsics": np.array([k.fx, k.fy, k.cx, k.cy], dtype=np.float32),
        "camera_pose": np.concatenate([frame.camera.position, frame.camera.quat]).astype(np.float32),
        "scene_seed": np.int64(seed),
        "target": np.int16(target.instance_id),
        "target_type": target.type_name,
        "n_objects": np.int8(len(objects)),
    }


def scene_samples(world: World, split: str, seed: int) -> list[dict]:
    """All samples of one scene: up to 3 visible targets with up to 2 expressions each."""
    spec = compose_scene(split, seed)
    world.reset(seed=seed, split=spec.split, scene=spec)
    objects = world.ground_truth()
    frame = downsample(world.observe(("overhead",)).view("overhead"))
    rng = np.random.default_rng((seed, 1))  # its own stream: phrasing never shifts the layout
    phrasing_rng = np.random.default_rng((seed, 2))  # and the words never shift which forms are chosen
    visible = [
        o
        for o in objects
        if object_type(o.type_name).graspable
        and np.count_nonzero(frame.instance_ids == o.instance_id) >= MIN_MASK_PIXELS
    ]
    samples, targets = [], 0
    for i in rng.permutation(len(visible)):
        if targets == TARGETS_PER_SCENE:
            break
        expressions = refer(objects, visible[i].instance_id, rng, k=EXPRESSIONS_PER_TARGET, phrasing_rng=phrasing_rng,
                            phrasing=PHRASINGS.get(split, TRAIN))
        targets += bool(expressions)
        samples += [_sample(frame, objects, visible[i], e, seed) for e in expressions]
    return samples


# -- shards ----------------------------------------------------------------------------------------

TEXT_FIELDS = ("text", "form", "target_type")


@dataclass(frozen=True)
class ShardJob:
    """One shard to fill: ``quota`` samples from its own run of scene seeds."""

    split: str
    seed: int
    index: int
    quota: int
    out_dir: str

    @property
    def file(self) -> str:
        return f"{self.split}-{self.index:05d}.npz"


def _stack(samples: list[dict]) -> dict[str, np.ndarray]:
    """One array per field; text becomes a fixed-width unicode array (no pickling on load)."""
    return {key: (np.array if key in TEXT_FIELDS else np.stack)([s[key] for s in samples]) for key in samples[0]}


def generate_shard(job: ShardJob, world: World, progress: Callable[[int], None]) -> dict:
    """Fill one shard from its own scene seeds, write it, and return its counts."""
    samples: list[dict] = []
    scenes = 0
    while len(samples) < job.quota:
        if scenes == SHARD_STRIDE:
            raise RuntimeError(f"shard {job.file} needed more than {SHARD_STRIDE} scenes for {job.quota} samples")
        seed = scene_seed(job.split, job.seed, job.index, scenes)
        new = scene_samples(world, job.split, seed)[: job.quota - len(samples)]
        samples += new
        scenes += 1
        progress(len(new))
    arrays = _stack(samples)
    np.savez_compressed(Path(job.out_dir) / job.file, **arrays)
    return {
        "file": job.file,
        "samples": len(samples),
        "scenes": scenes,
        "bands": Counter(f"L{b}" for b in arrays["band"].tolist()),
        "target_types": Counter(arrays["target_type"].tolist()),
    }


_worker_world: World | None = None
_worker_progress: multiprocessing.Queue | None = None


def _init_worker(progress: multiprocessing.Queue) -> None:
    global _worker_world, _worker_progress
    _worker_world, _worker_progress = World(image_size=RENDER_SIZE), progress


def _run_in_worker(job: ShardJob) -> dict:
    return generate_shard(job, _worker_world, _worker_progress.put)


def _check_split(split: str) -> str:
    if split not in SPLITS:
        raise ToolInputError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    return split


def _check_count(name: str, value: int, low: int, high: int) -> None:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not low <= value <= high:
        raise ToolInputError(f"{name} must be an integer from {low} to {high}, got {value!r}")


def plan_shards(split: str, n: int, out_dir: str, seed: int = 0, shard_size: int = SHARD_SIZE) -> list[ShardJob]:
    """Split ``n`` samples into shards of ``shard_size``; checks every argument first."""
    _check_split(split)
    _check_count("n", n, 1, MAX_SAMPLES)
    _check_count("seed", seed, 0, MAX_SEED - 1)
    _check_count("shard_size", shard_size, 1, SHARD_SIZE)
    starts = range(0, n, shard_size)
    return [ShardJob(split, seed, k, min(shard_size, n - start), str(out_dir)) for k, start in enumerate(starts)]


def generate(
    split: str, n: int, out_dir: str | Path, seed: int = 0, workers: int = 2, shard_size: int = SHARD_SIZE
) -> dict:
    """Write ``n`` samples of ``split`` as shards plus a manifest; returns the manifest.

    Each worker process renders whole shards with its own ``World``; the result depends
    on ``(split, n, seed, shard_size)`` only, not on ``workers``.
    """
    jobs = plan_shards(split, n, str(out_dir), seed, shard_size)
    _check_count("workers", workers, 1, 64)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with tqdm(total=n, unit="sample", desc=f"refgrasp {split}") as bar:
        if workers == 1:
            world = World(image_size=RENDER_SIZE)
            try:
                shards = [generate_shard(job, world, bar.update) for job in jobs]
            finally:
                world.close()
        else:
            context = multiprocessing.get_context("spawn")  # a fresh interpreter: no inherited GL state
            progress = context.Queue()
            with context.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=(progress,)) as pool:
                pending = pool.map_async(_run_in_worker, jobs, chunksize=1)
                while not pending.ready():
                    try:
                        bar.update(progress.get(timeout=0.2))
                    except queue.Empty:
                        pass
                shards = pending.get()
        bar.update(n - bar.n)
    wall = time.perf_counter() - start
    manifest = {
        "split": split,
        "samples": n,
        "seed": seed,
        "shard_size": shard_size,
        "image_size": list(IMAGE_SIZE),
        "shards": [{key: s[key] for key in ("file", "samples", "scenes")} for s in shards],
        "scenes": sum(s["scenes"] for s in shards),
        "wall_seconds": round(wall, 3),
        "samples_per_second": round(n / wall, 2),
        "workers": workers,
        "bands": dict(sorted(sum((s["bands"] for s in shards), Counter()).items())),
        "target_types": dict(sorted(sum((s["target_types"] for s in shards), Counter()).items())),
    }
    (Path(out_dir) / f"manifest-{split}.json").write_text(json.dumps(manifest, indent=2))
    return manifest


# -- loading ---------------------------------------------------------------------------------------


class RefGraspShards(torch.utils.data.Dataset):
    """All samples of one split's shards; each item is a dict of numpy arrays (text as str).

    Shards are decompressed whole on first use and the ``cache_shards`` most recent ones
    are kept in RAM (about 30 MB each), so sequential or shard-local access is cheap.
    """

    def __init__(self, directory: str | Path, split: str, cache_shards: int = 8) -> None:
        self.directory = Path(directory)
        manifest_path = self.directory / f"manifest-{_check_split(split)}.json"
        if not manifest_path.is_file():
            raise ToolInputError(f"no {manifest_path.name} in {self.directory}; run 'maple-agent data generate' first")
        self.manifest = json.loads(manifest_path.read_text())
        self.files = [self.directory / s["file"] for s in self.manifest["shards"]]
        self.ends = np.cumsum([s["samples"] for s in self.manifest["shards"]]).tolist()
        self.cache_shards = cache_shards
        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()

    def __len__(self) -> int:
        return self.ends[-1] if self.ends else 0

    def target_types(self) -> list[str]:
        """Each sample's target type, read without decompressing the images."""
        types: list[str] = []
        for file in self.files:
            with np.load(file, allow_pickle=False) as shard:
                types += [str(t) for t in shard["target_type"]]
        return types

    def _shard(self, index: int) -> dict[str, np.ndarray]:
        if index in self._cache:
            self._cache.move_to_end(index)
        else:
            with np.load(self.files[index], allow_pickle=False) as shard:
                self._cache[index] = {key: shard[key] for key in shard.files}
            if len(self._cache) > self.cache_shards:
                self._cache.popitem(last=False)
        return self._cache[index]

    def __getitem__(self, index: int) -> dict:
        if not -len(self) <= index < len(self):
            raise IndexError(f"sample {index} out of range for {len(self)} samples")
        index %= len(self)
        shard = bisect_right(self.ends, index)
        local = index - (self.ends[shard - 1] if shard else 0)
        item = {key: values[local] for key, values in self._shard(shard).items()}
        for key in TEXT_FIELDS:
            if key in item:  # shards written before forms were stored have none
                item[key] = str(item[key])
        return item

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_cache": OrderedDict()}  # DataLoader workers load their own shards


# -- command line ----------------------------------------------------------------------------------


def cmd_generate(args: argparse.Namespace) -> int:
    """``maple-agent data generate`` (flags in ``maple_agent/cli/``)."""
    manifest = generate(args.split, args.n, args.out, seed=args.seed, workers=args.workers)
    print(json.dumps(manifest, indent=2))
    return 0
