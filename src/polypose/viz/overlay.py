"""Skeletons drawn over frames (OpenCV): per-person colours by track id, low-confidence joints hollow."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from ..conventions import FloatArray
from ..detect.run import SessionDetections
from ..io.video import Session
from ..skeleton import BLAZEPOSE33, Skeleton

_PALETTE = [(230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240),
            (240, 50, 230), (210, 245, 60), (250, 190, 190), (0, 128, 128)]  # RGB


def track_colour(track_id: int) -> tuple[int, int, int]:
    """A stable RGB colour for a track id (grey for -1)."""
    return (160, 160, 160) if track_id < 0 else _PALETTE[track_id % len(_PALETTE)]


def draw_people(rgb: NDArray[np.uint8], skeleton: Skeleton, keypoints: FloatArray, confidence: FloatArray,
                track_ids: Iterable[int], min_confidence: float = 0.5, label: str | None = None) -> NDArray[np.uint8]:
    """A copy of ``rgb`` with every person drawn.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    keypoints : (P, J, 2) px, NaN = missing
    confidence : (P, J)
    track_ids : P ints; -1 slots are skipped
    label : str, optional
        Text written in the top-left corner (e.g. camera and frame).
    """
    out = np.ascontiguousarray(rgb.copy())
    scale = max(out.shape[:2]) / 1000.0
    thick, radius = max(1, round(3 * scale)), max(2, round(5 * scale))
    for kp, conf, tid in zip(keypoints, confidence, track_ids, strict=False):
        if tid < 0:
            continue
        colour = track_colour(int(tid))
        ok = np.isfinite(kp).all(-1)
        for a, b in skeleton.bone_indices:
            if ok[a] and ok[b] and min(conf[a], conf[b]) >= min_confidence:
                cv2.line(out, _pt(kp[a]), _pt(kp[b]), colour, thick, cv2.LINE_AA)
        for j in np.nonzero(ok)[0]:
            cv2.circle(out, _pt(kp[j]), radius, colour, -1 if conf[j] >= min_confidence else 1, cv2.LINE_AA)
        head = kp[ok].min(axis=0) if ok.any() else None
        if head is not None:
            cv2.putText(out, f"#{tid}", (int(head[0]), max(int(head[1]) - 2 * radius, 12)), cv2.FONT_HERSHEY_SIMPLEX,
                        0.8 * scale, colour, thick, cv2.LINE_AA)
    if label:
        cv2.putText(out, label, (10, int(30 * scale) + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.9 * scale, (255, 255, 255),
                    thick + 1, cv2.LINE_AA)
    return out


def _pt(p: FloatArray) -> tuple[int, int]:
    return round(float(p[0])), round(float(p[1]))


class OverlayVideoWriter:
    """Writes RGB frames to an MP4 (OpenCV's ``mp4v``), downscaled so the long side is at most ``max_side`` px."""

    def __init__(self, path: Path, fps: float, max_side: int = 960) -> None:
        self.path, self.fps, self.max_side = path, fps, max_side
        self._writer: cv2.VideoWriter | None = None

    def write(self, rgb: NDArray[np.uint8]) -> None:
        """Append one frame."""
        s = min(1.0, self.max_side / max(rgb.shape[:2]))
        frame = cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else rgb
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fourcc = cv2.VideoWriter.fourcc(*"mp4v")
            self._writer = cv2.VideoWriter(str(self.path), fourcc, self.fps, (frame.shape[1], frame.shape[0]))
        self._writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        """Finish the file."""
        if self._writer is not None:
            self._writer.release()


def save_png(path: Path, rgb: NDArray[np.uint8], max_side: int = 960) -> None:
    """Save an RGB image as PNG, downscaled so the long side is at most ``max_side`` px."""
    s = min(1.0, max_side / max(rgb.shape[:2]))
    img = cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else rgb
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


def write_overlays(session: Session, detections: SessionDetections, out_dir: Path, video: bool = True,
                   png_frames: int = 1) -> list[Path]:
    """Per camera, ``<out_dir>/<camera>.mp4`` with everyone drawn and ``png_frames`` evenly spaced PNGs.

    Returns the written paths.
    """
    written: list[Path] = []
    for src, cam in zip(session.sources, detections.cameras, strict=True):
        if not len(cam.frames):
            continue
        picks = ((np.arange(png_frames) + 0.5) / max(png_frames, 1) * len(cam.frames)).astype(int)
        pngs = set(cam.frames[picks].tolist())  # evenly spaced, the middle frame when png_frames = 1
        writer = OverlayVideoWriter(out_dir / f"{cam.name}.mp4", src.fps) if video else None
        row = {int(f): i for i, f in enumerate(cam.frames)}
        for idx, rgb in src.frames(cam.frames):
            i = row[idx]
            img = draw_people(rgb, BLAZEPOSE33, cam.keypoints[i], cam.visibility[i], cam.track_id[i],
                              label=f"{cam.name}  frame {idx}  {int(cam.n_people[i])} people")
            if writer is not None:
                writer.write(img)
            if idx in pngs:
                path = out_dir / f"{cam.name}_frame{idx:06d}.png"
                save_png(path, img)
                written.append(path)
        if writer is not None:
            writer.close()
            written.append(writer.path)
    return written
