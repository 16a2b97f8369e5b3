"""The model card that ships beside a checkpoint: what it was trained on, how, and how well."""

from __future__ import annotations

import json
from pathlib import Path


def write_model_card(path: str | Path, meta: dict, figures: list[dict], curves: list[dict] | None = None) -> Path:
    config = meta.get("train_config", {})
    lines = [
        f"# MapleGrasp model card — variant `{config.get('variant', 'maplegrasp')}`",
        "",
        "Trained from scratch on the CPU with maple-agent's own data and script (no pretrained weights).",
        "",
        "## Data",
        f"- RefGraspNet (synthetic, this repo): {meta.get('train_samples', '?')} training samples from `{config.get('data')}`",
        f"- data command: `{meta.get('data_command', 'maple-agent data generate --split train ...')}`",
        "- seen object types only; test-unseen uses the held-out 30 % of types",
        "",
        "## Training",
        f"- command: `{config.get('command') or 'maple-agent train --config ...'}`",
        f"- seed {config.get('seed')}, {config.get('steps')} steps × batch {config.get('batch_size')}, lr {config.get('lr')}, "
        f"stage I (mask only) for the first {config.get('stage1_fraction')} of steps, alpha {config.get('alpha')}",
        f"- wall time {meta.get('train_seconds', '?')} s on {config.get('threads')} CPU threads, torch {meta.get('torch')}",
        f"- parameters: {meta.get('params')}",
        "",
        "## Figures (`maple-agent eval perception --split SPLIT --n N --json`)",
        "",
        "| split | n | Top-1 | Top-5 | mask IoU | L1 | L2 | L3 | L4 | latency ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for f in figures:
        bands = [f["by_band"].get(f"L{b}") for b in range(1, 5)]
        band_cells = " | ".join("—" if b is None else f"{b:.3f}" for b in bands)
        lines.append(
            f"| {f['split']} | {f['n']} | {f['top1']:.3f} | {f['top5']:.3f} | {f['mask_iou']:.3f} | {band_cells} | {f['latency_ms_median']:.1f} |"
        )
    if curves:
        last = curves[-1]
        lines += ["", "## Last logged losses", "", "```", json.dumps(last), "```"]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path
