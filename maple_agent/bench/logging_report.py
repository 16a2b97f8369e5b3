"""The logging bench's side figures and its report: the candidate image encodings' cost
on a rendered frame (what the recorder's choice rests on), and logging.json, logging.md
and logging.png under ``--out``.
"""

from __future__ import annotations

import base64
import json
import time
import warnings
from pathlib import Path

import numpy as np
import zstandard


def best_seconds(fn, repeats: int = 5) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def encoding_figures(world, repeats: int = 10) -> dict:
    """Per-frame cost of the candidate encodings on a rendered frame (what the choice rests on)."""
    import cv2

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import foxglove.messages as fox

    from maple_agent.episode.recorder import PNG_PARAMS

    view = world.observe(("overhead",)).view("overhead")
    bgr = cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR)

    def timed(fn):
        fn()
        start = time.perf_counter()
        for _ in range(repeats):
            out = fn()
        return (time.perf_counter() - start) / repeats * 1000, out

    codecs = {}
    for name, ext, params in (
        ("png-1", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 1]),
        ("png-1 no filter (chosen)", ".png", PNG_PARAMS),
        ("png-6", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 6]),
        ("webp-lossless", ".webp", [cv2.IMWRITE_WEBP_QUALITY, 101]),
        ("jpeg-90", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 90]),
    ):
        ms, (_, buf) = timed(lambda: cv2.imencode(ext, bgr, params))
        lossless = bool(np.array_equal(cv2.imdecode(buf, cv2.IMREAD_COLOR), bgr))
        codecs[name] = {"encode_ms": round(ms, 3), "kb": round(len(buf) / 1e3, 1), "lossless": lossless}
    _, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    png = png.tobytes()
    depth = view.depth.astype("<f4").tobytes()
    h, w = view.depth.shape
    stamp = fox.Timestamp(1, 2)
    image_proto, _ = timed(
        lambda: fox.CompressedImage(timestamp=stamp, frame_id="overhead", data=png, format="png").encode())
    image_json, _ = timed(lambda: json.dumps({"timestamp": {"sec": 1, "nsec": 2}, "frame_id": "overhead",
                                              "data": base64.b64encode(png).decode(), "format": "png"}).encode())
    depth_proto, proto_bytes = timed(lambda: fox.RawImage(timestamp=stamp, frame_id="overhead", width=w, height=h,
                                                          encoding="32FC1", step=4 * w, data=depth).encode())
    depth_json, json_bytes = timed(
        lambda: json.dumps({"timestamp": {"sec": 1, "nsec": 2}, "frame_id": "overhead", "width": w, "height": h,
                            "encoding": "32FC1", "step": 4 * w, "data": base64.b64encode(depth).decode()}).encode()
    )
    return {
        "frame": [w, h],
        "rgb_codecs": codecs,
        "compressed_image_encode_ms": {"protobuf": round(image_proto, 4), "json_base64": round(image_json, 4)},
        "depth_raw_image_encode_ms": {"protobuf": round(depth_proto, 4), "json_base64": round(depth_json, 4)},
        "depth_kb": {"protobuf": round(len(proto_bytes) / 1e3, 1), "json_base64": round(len(json_bytes) / 1e3, 1),
                     "protobuf_zstd": round(len(zstandard.compress(proto_bytes)) / 1e3, 1)},
    }


def write_report(out_dir: Path, figures: dict, rows: list[dict]) -> None:
    """logging.json (figures and every episode), logging.md (tables), logging.png (plots)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for row in rows:
        row.pop("path", None)
    (out_dir / "logging.json").write_text(json.dumps({"figures": figures, "episodes": rows}, indent=2))
    (out_dir / "logging.md").write_text(_tables(figures, rows))
    _plot(out_dir / "logging.png", figures, rows)


def _tables(figures: dict, rows: list[dict]) -> str:
    lines = [
        "| seed | repeat | writer | wall s | sim s | steps | on caller's thread s "
        "| writer's CPU off the thread s | MB |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['repeat']} | {r['writer']} | {r['wall_s']:.3f} | {r['sim_s']:.2f} | {r['steps']} | "
            f"{r.get('caller_s', 0):.3f} | {r.get('background_cpu_s', 0):.3f} | {r.get('bytes', 0) / 1e6:.3f} |"
        )
    lines += [
        "",
        f"| writer | overhead, median of {figures['overhead_pairs']} pairs (90 % interval) | mean "
        "| on the control loop's thread | recorder calls alone | CPU off the thread |",
        "|---|---|---|---|---|---|",
    ]
    for name, w in figures["writers"].items():
        lines.append(
            f"| {name}{' (the Toolbox default)' if name == figures['writer'] else ''} | "
            f"{w['overhead_fraction'] * 100:.2f} % ({w['overhead_fraction_90ci'][0] * 100:.2f} to "
            f"{w['overhead_fraction_90ci'][1] * 100:.2f} %) | {w['overhead_fraction_mean'] * 100:.2f} % | "
            f"{w['overhead_fraction_on_thread'] * 100:.2f} % | "
            f"{w['recorder_calls_fraction'] * 100:.2f} % | {w['background_cpu_fraction'] * 100:.2f} % |"
        )
    lines += [
        "",
        f"goal <= 5 %; process / in-process overhead: {figures['process_vs_in_process_overhead']}",
        f"{figures['mb_per_episode']} MB per episode, {figures['mb_per_observation']} MB per observation; "
        f"read {figures['read_mb_per_s']} MB/s ({figures['read_messages_per_s']} messages/s)",
        "",
        "| RGB codec | encode ms | KB | lossless |",
        "|---|---|---|---|",
    ]
    for name, c in figures["encodings"]["rgb_codecs"].items():
        lines.append(f"| {name} | {c['encode_ms']} | {c['kb']} | {c['lossless']} |")
    return "\n".join(lines) + "\n"


def _plot(path: Path, figures: dict, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    seeds = sorted({r["seed"] for r in rows})
    x = np.arange(len(seeds))
    for offset, writer, colour in ((-0.27, "none", "tab:grey"), (0.0, "process", "tab:blue"),
                                   (0.27, "in-process", "tab:orange")):
        walls = [min(r["wall_s"] for r in rows if r["seed"] == s and r["writer"] == writer) for s in seeds]
        left.bar(x + offset, walls, width=0.27, color=colour,
                 label="without a recorder" if writer == "none" else f"{writer} writer")
    left.set_xticks(x, [str(s) for s in seeds])
    left.set_xlabel("episode seed")
    left.set_ylabel("episode wall s (fastest of repeats)")
    left.set_title(f"{figures['writer']} writer: overhead {figures['overhead_fraction'] * 100:.1f} % (A/B), "
                   f"{figures['overhead_fraction_on_thread'] * 100:.1f} % on thread")
    left.legend()
    codecs = figures["encodings"]["rgb_codecs"]
    right.bar(list(codecs), [c["encode_ms"] for c in codecs.values()],
              color=["tab:blue" if c["lossless"] else "tab:red" for c in codecs.values()])
    right.set_yscale("log")
    right.tick_params(axis="x", labelrotation=25, labelsize=8)
    right.set_ylabel("ms per frame (log)")
    right.set_title("RGB encode at {}x{} (red: lossy)".format(*figures["encodings"]["frame"]))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
