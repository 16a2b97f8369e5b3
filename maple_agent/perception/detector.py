"""One face for language-driven grasp detection: a camera view and a query in, a mask and
ranked 4-DoF grasps out (lift them with ``lift6d``).

Pure perception: it takes an RGB-D ``CameraView`` (a real camera's would do) and never
the simulator or its instance ids.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from maple_agent.errors import ToolInputError
from maple_agent.perception.grasp_maps import extract_grasps
from maple_agent.perception.maplegrasp import checkpoint
from maple_agent.perception.maplegrasp.model import normalise_input
from maple_agent.types import CameraView, Grasp2D

NETWORK_SIZE = (160, 120)  # (width, height) the network sees
# The network's tensor layout at inference: channels-last runs oneDNN's depthwise
# convolutions faster at batch 1 on a CPU, with the same outputs (``maple-agent bench latency``).
MEMORY_FORMATS = {"channels-last": torch.channels_last, "contiguous": torch.contiguous_format}


@dataclass(frozen=True)
class Detection:
    query: str
    mask: np.ndarray  # (H, W) mask probability at the view's resolution
    confidence: float  # mean mask probability over the predicted region
    quality: np.ndarray | None  # (H, W) grasp quality at the view's resolution; None when grasps were not asked for
    grasps: list[Grasp2D]  # ranked, in the view's pixel coordinates
    # the network's (f, sentence), for pooling again
    features: tuple | None = field(default=None, repr=False, compare=False)


def resize_view(rgb: np.ndarray, depth: np.ndarray,
                size: tuple[int, int] = NETWORK_SIZE) -> tuple[np.ndarray, np.ndarray]:
    if rgb.shape[1::-1] == size:
        return rgb, depth
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA), cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)


def scale_grasp(grasp: Grasp2D, scale: float) -> Grasp2D:
    """A grasp found at one resolution, in the pixel coordinates of another (pixel centres kept)."""
    return Grasp2D(
        (grasp.u + 0.5) * scale - 0.5,
        (grasp.v + 0.5) * scale - 0.5,
        grasp.theta,
        grasp.width * scale,
        grasp.height * scale,
        grasp.quality,
    )


class MapleDetector:
    """The MapleGrasp network behind ``detect(view, query)``."""

    def __init__(self, checkpoint_path: str | Path | None = None, threads: int | None = None,
                 memory_format: str = "channels-last") -> None:
        if memory_format not in MEMORY_FORMATS:
            raise ToolInputError(f"unknown memory format {memory_format!r}; choose one of {', '.join(MEMORY_FORMATS)}")
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path else checkpoint.shipped_checkpoint()
        self.model, self.reader, self.meta = checkpoint.load(self.checkpoint_path)
        self.memory_format = MEMORY_FORMATS[memory_format]
        self.model.to(memory_format=self.memory_format)
        self.sha256 = checkpoint.sha256(self.checkpoint_path)
        if threads:
            torch.set_num_threads(threads)

    def unread(self, query: str) -> list[str]:
        """The words of ``query`` this network cannot read: with the word reader every word it
        was never trained on, with the pretrained encoder only what has no word piece."""
        return self.reader.unknown(query)

    @property
    def params(self) -> int:
        return sum(p.numel() for p in self.model.parameters())

    def infer(self, rgb: np.ndarray, depth: np.ndarray, query: str, pooling_mask: np.ndarray | None = None,
              features: tuple | None = None, grasps: bool = True):
        """Raw network outputs at network resolution: (mask probability, grasp maps (None
        without ``grasps``), confidence, features). ``features`` from an earlier call on the
        same view and query skip the encoders, the fusion and the FPN."""
        pool = None if pooling_mask is None else torch.from_numpy(pooling_mask.astype(np.float32))[None, None]
        with torch.inference_mode():
            if features is None:
                text = self.reader.encode([query])
                image = normalise_input(torch.from_numpy(np.ascontiguousarray(rgb))[None],
                                        torch.from_numpy(depth.astype(np.float32))[None])
                features = self.model.features(image.contiguous(memory_format=self.memory_format), text)
            out = self.model.decode(*features, depth.shape[:2], pooling_mask=pool, grasps=grasps)
        maps = None if out.grasp_maps is None else out.grasp_maps[0].numpy()
        return out.mask[0, 0].numpy(), maps, float(out.confidence[0]), features

    def detect(self, view: CameraView, query: str, pooling_mask: np.ndarray | None = None, k: int = 5,
               reuse: Detection | None = None, grasps: bool = True) -> Detection:
        """``reuse``: an earlier detection of ``query`` on this ``view``, whose features are pooled
        again. ``grasps=False``: the mask and its confidence only (no grasps, no quality map);
        ``detect(..., reuse=that)`` adds them at the cost of the grasp heads alone."""
        if not isinstance(query, str) or not query.strip():
            raise ToolInputError("query must be a non-empty referring expression, e.g. 'the red can'")
        rgb, depth = resize_view(view.rgb, view.depth)
        small_pool = None
        if pooling_mask is not None:
            small_pool = cv2.resize(np.asarray(pooling_mask, np.float32), NETWORK_SIZE, interpolation=cv2.INTER_AREA)
        features = reuse.features if reuse is not None and reuse.query == query else None
        mask, maps, confidence, features = self.infer(rgb, depth, query, small_pool, features, grasps)
        height, width = view.depth.shape
        scale = width / NETWORK_SIZE[0]
        found = []
        if maps is not None:
            region = mask if small_pool is None else small_pool
            found = [scale_grasp(g, scale) for g in extract_grasps(maps, region if (region > 0.5).any() else None, k=k)]
        return Detection(
            query=query,
            mask=cv2.resize(mask, (width, height), interpolation=cv2.INTER_LINEAR),
            confidence=confidence,
            quality=None if maps is None else cv2.resize(maps[0], (width, height), interpolation=cv2.INTER_LINEAR),
            grasps=found,
            features=features,
        )
