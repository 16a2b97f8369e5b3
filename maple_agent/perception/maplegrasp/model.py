"""The MapleGrasp network: RGB-D + text → referred-object mask, then mask-pooled grasp maps.

Stage I predicts the mask ``M = sigmoid(f · z)`` from multimodal FPN features ``f`` and a
projection ``z`` of the sentence. Stage II pools ``f * M`` (M detached: with gradients
through it the mask collapses as soon as grasp training starts) and predicts quality,
cos 2θ, sin 2θ and width maps. The pooling mask can be supplied from outside, which is
how mask ensembling swaps in another source's mask.

Sized for CPUs: depthwise-separable convolutions, 160×120 input, features at 1/2 scale,
cross-attention to text tokens at 1/8 and 1/16, and one self-attention layer at 1/16 so
objects can be compared with each other (leftmost, behind X, between X and Y).

The grasp head's blocks may be dilated (``head_dilations``): an object's grasp angle is
read from its outline, and with two plain 3×3 blocks the head at an object's centre sees
10 px, less than a book or a pill is long (measured: with the ground-truth mask pooled,
2 in 3 of their grasps pointed the wrong way). Dilations 1, 2, 4, 8 see 62 px.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from maple_agent.perception.maplegrasp.text import TEXT_ENCODERS, text_branch

VARIANTS = ("maplegrasp", "no-pooling", "standard-l1")


@dataclass(frozen=True)
class ModelConfig:
    vocabulary_size: int
    variant: str = "maplegrasp"
    text_dim: int = 128
    widths: tuple[int, int, int, int] = (24, 48, 96, 128)
    feature_dim: int = 48
    heads: int = 4
    head_dilations: tuple[int, ...] = (1, 1)  # the grasp head's blocks; (1, 1): the first shipped models
    text_encoder: str = "words"  # what reads the query (see text.py); "words": the first shipped models

    def to_dict(self) -> dict:
        return asdict(self)


def _coords(x: torch.Tensor) -> torch.Tensor:
    b, _, h, w = x.shape
    ys = torch.linspace(-1, 1, h, device=x.device).view(1, 1, h, 1).expand(b, 1, h, w)
    xs = torch.linspace(-1, 1, w, device=x.device).view(1, 1, 1, w).expand(b, 1, h, w)
    return torch.cat([x, xs, ys], dim=1)


class SeparableBlock(nn.Module):
    """Depthwise 3×3 then pointwise 1×1, residual. Decoder blocks at 1/2 scale skip
    batch norm: there it costs a third of a training step on a CPU and buys nothing."""

    def __init__(self, cin: int, cout: int, stride: int = 1, norm: bool = True, dilation: int = 1) -> None:
        super().__init__()
        layers = [nn.Conv2d(cin, cin, 3, stride, dilation, dilation=dilation, groups=cin, bias=not norm)]
        layers += [nn.BatchNorm2d(cin)] if norm else []
        layers += [nn.Conv2d(cin, cout, 1, bias=not norm)]
        layers += [nn.BatchNorm2d(cout)] if norm else []
        self.body = nn.Sequential(*layers)
        self.skip = nn.Identity() if stride == 1 and cin == cout else nn.Conv2d(cin, cout, 1, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.body(x) + self.skip(x))


class TextFusion(nn.Module):
    """Visual tokens attend to text tokens, then FiLM by the sentence (the paper's fusion)."""

    def __init__(self, channels: int, text_dim: int, heads: int, self_attention: bool) -> None:
        super().__init__()
        self.inp = nn.Conv2d(channels + 2, channels, 1)
        self.text = nn.Linear(text_dim, channels)
        self.cross = nn.MultiheadAttention(channels, heads, batch_first=True)
        self.norm = nn.LayerNorm(channels)
        self.film = nn.Linear(text_dim, 2 * channels)
        self.self_attention = (
            nn.TransformerEncoderLayer(channels, heads, 2 * channels, dropout=0.0, batch_first=True)
            if self_attention
            else None
        )

    def forward(self, x: torch.Tensor, tokens: torch.Tensor, sentence: torch.Tensor,
                valid: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        x = self.inp(_coords(x))
        seq = x.flatten(2).transpose(1, 2)
        attended, _ = self.cross(seq, self.text(tokens), self.text(tokens), key_padding_mask=~valid)
        seq = self.norm(seq + attended)
        gamma, beta = self.film(sentence).chunk(2, dim=-1)
        seq = F.relu(seq * (1 + gamma.unsqueeze(1)) + beta.unsqueeze(1))
        if self.self_attention is not None:
            seq = self.self_attention(seq)
        return seq.transpose(1, 2).reshape(b, c, h, w)


@dataclass
class MapleOutput:
    mask_logits: torch.Tensor  # (B, 1, H, W)
    # (B, 4, H, W): quality, cos 2θ, sin 2θ, width (clamped in eval mode); None: not asked for
    grasp_maps: torch.Tensor | None
    confidence: torch.Tensor  # (B,) mean mask probability over the predicted region

    @property
    def mask(self) -> torch.Tensor:
        return torch.sigmoid(self.mask_logits)


class MapleGrasp(nn.Module):
    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.variant not in VARIANTS:
            raise ValueError(f"unknown variant {config.variant!r}; choose from {VARIANTS}")
        if config.text_encoder not in TEXT_ENCODERS:
            raise ValueError(f"unknown text encoder {config.text_encoder!r}; choose from {TEXT_ENCODERS}")
        self.config = config
        c0, c1, c2, c3 = config.widths
        fd = config.feature_dim
        self.stem = nn.Sequential(nn.Conv2d(6, c0, 3, 2, 1, bias=False), nn.BatchNorm2d(c0), nn.ReLU())  # 1/2
        self.stage1 = nn.Sequential(SeparableBlock(c0, c1, 2), SeparableBlock(c1, c1))  # 1/4
        self.stage2 = nn.Sequential(SeparableBlock(c1, c2, 2), SeparableBlock(c2, c2))  # 1/8
        self.stage3 = nn.Sequential(SeparableBlock(c2, c3, 2), SeparableBlock(c3, c3))  # 1/16
        self.text = text_branch(config.text_encoder, config.vocabulary_size, config.text_dim)
        self.fuse2 = TextFusion(c2, config.text_dim, config.heads, self_attention=False)
        self.fuse3 = TextFusion(c3, config.text_dim, config.heads, self_attention=True)
        self.lat3, self.lat2, self.lat1, self.lat0 = (nn.Conv2d(c, fd, 1) for c in (c3, c2, c1, c0))
        self.film1 = nn.Linear(config.text_dim, 2 * fd)
        self.smooth = nn.Sequential(SeparableBlock(fd, fd, norm=False), SeparableBlock(fd, fd, norm=False))
        self.mask_proj = nn.Linear(config.text_dim, fd + 1)  # z and a bias
        first, *rest = config.head_dilations
        self.grasp_head = nn.Sequential(
            SeparableBlock(fd, 32, norm=False, dilation=first),
            *(SeparableBlock(32, 32, norm=False, dilation=d) for d in rest),
            nn.Conv2d(32, 4, 1),
        )

    def features(self, image: torch.Tensor, text) -> tuple[torch.Tensor, torch.Tensor]:
        """Multimodal FPN features ``f`` at 1/2 scale and the sentence embedding; ``text`` is
        what the checkpoint's reader made of the queries (token ids, or ``PretrainedText``)."""
        tokens, sentence, valid = self.text(text)
        x0 = self.stem(_coords(image))
        x1 = self.stage1(x0)
        x2 = self.fuse2(self.stage2(x1), tokens, sentence, valid)
        x3 = self.fuse3(self.stage3(x2), tokens, sentence, valid)
        p = self.lat3(x3)
        p = F.interpolate(p, size=x2.shape[-2:], mode="bilinear", align_corners=False) + self.lat2(x2)
        p = F.interpolate(p, size=x1.shape[-2:], mode="bilinear", align_corners=False) + self.lat1(x1)
        gamma, beta = self.film1(sentence).chunk(2, dim=-1)
        p = F.relu(p * (1 + gamma[..., None, None]) + beta[..., None, None])
        p = F.interpolate(p, size=x0.shape[-2:], mode="bilinear", align_corners=False) + self.lat0(x0)
        return self.smooth(p), sentence

    def forward(self, image: torch.Tensor, text, pooling_mask: torch.Tensor | None = None) -> MapleOutput:
        """``image`` (B, 4, H, W): RGB in [0,1] and depth in metres; ``pooling_mask`` (B, 1, H, W) optional."""
        f, sentence = self.features(image, text)
        return self.decode(f, sentence, image.shape[-2:], pooling_mask)

    def decode(self, f: torch.Tensor, sentence: torch.Tensor, size: tuple[int, int],
               pooling_mask: torch.Tensor | None = None,
               grasps: bool = True) -> MapleOutput:
        """The mask and the grasp maps at ``size`` from ``features``' output: a small part of
        the network's cost, so pooling a second mask (ensembling) reuses the first pass's
        features. ``grasps=False``: the mask and its confidence only (``grasp_maps`` None), for
        a caller that pools another mask when the confidence is low and grasps only then."""
        zb = self.mask_proj(sentence)
        z, bias = zb[:, :-1], zb[:, -1]
        logits_small = torch.einsum("bchw,bc->bhw", f, z).unsqueeze(1) / f.shape[1] ** 0.5 + bias.view(-1, 1, 1, 1)
        size = tuple(size)
        mask_logits = F.interpolate(logits_small, size=size, mode="bilinear", align_corners=False)
        probability = torch.sigmoid(mask_logits)
        region = (probability > 0.5).float()
        confidence = (probability * region).flatten(1).sum(1) / region.flatten(1).sum(1).clamp(min=1.0)
        if not grasps:
            return MapleOutput(mask_logits, None, confidence)
        if self.config.variant == "no-pooling":
            pooled = f
        else:
            if pooling_mask is None:
                pool = torch.sigmoid(logits_small).detach()
            else:
                pool = F.interpolate(pooling_mask.float(), size=f.shape[-2:], mode="bilinear", align_corners=False)
            pooled = f * pool
        # Four maps: upsampled and squashed map by map, so laid out map by map (contiguous);
        # a channels-last tensor here makes tanh on its angle channels 15× slower on a CPU.
        raw = F.interpolate(self.grasp_head(pooled).contiguous(), size=size, mode="bilinear", align_corners=False)
        # Quality and width stay linear while training: a sigmoid or softplus there saturates
        # at the all-zero map most pixels want, its gradient vanishes and the head dies.
        quality, width = raw[:, :1], raw[:, 3:]
        if not self.training:
            quality, width = quality.clamp(0.0, 1.0), width.clamp(min=0.0)
        return MapleOutput(mask_logits, torch.cat([quality, torch.tanh(raw[:, 1:3]), width], dim=1), confidence)


def normalise_input(rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """uint8 RGB (B, H, W, 3) and depth in metres (B, H, W) → the network's (B, 4, H, W)."""
    image = rgb.float().permute(0, 3, 1, 2) / 255.0
    depth = depth.float().unsqueeze(1)
    depth = (depth - depth.flatten(1).median(dim=1).values.view(-1, 1, 1, 1)) * 10.0  # height above the table, ~dm
    return torch.cat([image, depth], dim=1)
