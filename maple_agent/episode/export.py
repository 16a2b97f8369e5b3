"""Frames of an episode log as PNG files: every camera of every observation, every mask
with its ranked grasps drawn, and a contact sheet of them all, in log order.

File names come from the log only through ``_file_stem``, so nothing lands outside the
folder asked for.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from maple_agent.episode.logged import Episode, grasps_2d
from maple_agent.errors import MapleAgentError
from maple_agent.types import Grasp2D


def draw_perception(rgb: np.ndarray, mask: np.ndarray | None, grasps: list[Grasp2D], top: int = 5) -> np.ndarray:
    """BGR image: the mask tinted green with its outline, the ranked grasps as rectangles
    (jaw plates thick, best in red, the rest in light blue, rank numbers beside them)."""
    image = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    if mask is not None:
        region = mask > 0.5
        tint = image.copy()
        tint[region] = (0.45 * tint[region] + 0.55 * np.array([60, 220, 60])).astype(np.uint8)
        image = tint
        contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(image, contours, -1, (40, 255, 40), 1, cv2.LINE_AA)
    for rank, grasp in reversed(list(enumerate(grasps[:top]))):
        corners = np.round(grasp.corners()).astype(np.int32)
        colour = (40, 40, 255) if rank == 0 else (255, 200, 0)
        cv2.polylines(image, [corners.reshape(-1, 1, 2)], True, colour, 1, cv2.LINE_AA)
        cv2.line(image, tuple(corners[0]), tuple(corners[3]), colour, 2, cv2.LINE_AA)  # jaw plates
        cv2.line(image, tuple(corners[1]), tuple(corners[2]), colour, 2, cv2.LINE_AA)
        cv2.putText(image, str(rank + 1), tuple(corners[0] + [2, -2]), cv2.FONT_HERSHEY_SIMPLEX, 0.35, colour, 1,
                    cv2.LINE_AA)
    return image


def _caption(image: np.ndarray, text: str) -> np.ndarray:
    band = np.full((18, image.shape[1], 3), 30, np.uint8)
    cv2.putText(band, text[:90], (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (235, 235, 235), 1, cv2.LINE_AA)
    return np.vstack([band, image])


class ExportError(MapleAgentError):
    """Frames could not be written where ``--export`` points."""

    kind = "export"
    default_hint = "Pass a folder (new or existing) on a writable disk with space; not a file, nor a path under one."


def _file_stem(text: str) -> str:
    """A name from the log (a camera's) made safe as part of a file name: no separators, no dots."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text)[:40] or "_"


def _export_folder(out_dir: str | Path) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--export {out}: that is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (NotADirectoryError, FileExistsError) as error:
        raise ExportError(f"--export {out}: part of that path is a file, not a folder ({error.filename})") from None
    except OSError as error:
        raise ExportError(f"--export {out}: cannot make the folder: {error.strerror}") from None
    return out.resolve()


def export_frames(episode: Episode, out_dir: str | Path, columns: int = 4, thumb_width: int = 320) -> dict:
    """PNG frames (every camera of every observation; every mask with its grasps drawn on
    the RGB it was predicted from) and a contact sheet of them all, in log order.

    File names come from the log only through ``_file_stem``, so every file lands in
    ``out_dir``; ``frames`` lists what was really written, ``skipped`` what the log could
    not give (a frame that is not in it), each with why."""
    out = _export_folder(out_dir)
    steps = {s.step: s for s in episode.steps}
    frames: list[tuple[int, str, np.ndarray]] = []
    skipped: list[str] = []
    for record in episode.observations:
        for camera in record.cameras:
            try:
                view = episode.view(record.observation_id, camera)
            except MapleAgentError as error:
                skipped.append(f"{record.observation_id} / {camera}: {error.message}")
                continue
            tool = steps[record.step].tool if record.step in steps else "?"
            image = _caption(cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR),
                             f"step {record.step} {tool}: {record.observation_id} / {camera}")
            frames.append((record.log_time, f"obs{record.index:02d}-{_file_stem(camera)}", image))
    for perception in episode.perceptions:
        record = episode.observation_of(perception)
        if record is None:
            skipped.append(f"{perception.mask_id}: no observation of it in the log")
            continue
        try:
            view = episode.view(record.observation_id, perception.camera)
            mask = episode.mask(perception)
        except MapleAgentError as error:
            skipped.append(f"{perception.mask_id}: {error.message}")
            continue
        ranked = grasps_2d(perception.grasps)
        image = draw_perception(view.rgb, mask, ranked)
        tool = steps[perception.step].tool if perception.step in steps else "?"
        query = f" '{perception.query}'" if perception.query else ""
        image = _caption(image, f"step {perception.step} {tool}:{query} {perception.mask_id}, {len(ranked)} grasps")
        frames.append((perception.log_time, f"mask{perception.index:02d}-{_file_stem(perception.camera)}", image))
    frames.sort(key=lambda item: item[0])
    written = [_write_png(out / f"frame-{number:03d}-{stem}.png", image)
               for number, (_, stem, image) in enumerate(frames)]
    sheet_path = None
    if frames:
        sheet = _contact_sheet([image for _, _, image in frames], columns, thumb_width)
        sheet = _caption(sheet, f"{episode.episode_id}: {episode.task or ''}  success={episode.success}")
        sheet_path = _write_png(out / "contact-sheet.png", sheet)
    return {"frames": [str(p) for p in written], "contact_sheet": str(sheet_path) if sheet_path else None,
            "skipped": skipped}


def _contact_sheet(images: list[np.ndarray], columns: int, thumb_width: int) -> np.ndarray:
    """The images as thumbnails ``thumb_width`` wide, ``columns`` to a row."""
    thumbs = []
    for image in images:
        scale = thumb_width / image.shape[1]
        thumbs.append(cv2.resize(image, (thumb_width, int(round(image.shape[0] * scale))),
                                 interpolation=cv2.INTER_AREA))
    height = max(t.shape[0] for t in thumbs)
    rows = []
    for start in range(0, len(thumbs), columns):
        row = [np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0))) for t in thumbs[start : start + columns]]
        row += [np.zeros((height, thumb_width, 3), np.uint8)] * (columns - len(row))
        rows.append(np.hstack(row))
    return np.vstack(rows)


def _write_png(path: Path, image: np.ndarray) -> Path:
    """Write ``image``; ``ExportError`` if it did not reach the disk (OpenCV only returns False)."""
    if not cv2.imwrite(str(path), image) or not path.is_file():
        raise ExportError(f"could not write {path}")
    return path
