"""Finding and reading the board images or videos of each camera, for a lens calibration (:mod:`..calibrate.board`).

A board folder holds, per camera, either a sub-folder whose name contains the camera's name (Pose2Sim's
``calibration/intrinsics/int_cam01_img/*.jpg``), or images or a video whose names start with it
(``cam01_01.jpg``, ``cam01.mp4``). The default folder of a session is ``<session>/calibration/intrinsics``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from ..errors import FileFormatError, MissingInputError
from .video import IMAGE_SUFFIXES, VIDEO_SUFFIXES, VideoSource

__all__ = ["board_frame_count", "board_frames", "board_media", "default_board_folder"]


def default_board_folder(session_root: Path) -> Path:
    """Where a session's board images are looked for without ``--board-images``."""
    return session_root / "calibration" / "intrinsics"


def _named(path: Path, camera: str) -> bool:
    """Whether ``path``'s name holds ``camera`` as a whole token (``int_cam01_img`` holds cam01, not cam011)."""
    return re.search(rf"(^|[^0-9A-Za-z]){re.escape(camera)}($|[^0-9A-Za-z])", path.stem) is not None


def board_media(folder: Path, cameras: Sequence[str]) -> dict[str, list[Path]]:
    """Each camera's board images or videos in ``folder``, sorted; one clear error naming what is missing."""
    if not folder.is_dir():
        raise MissingInputError("no board folder", folder, "put each camera's board images there (a folder "
                                "int_<camera>_img/ or files <camera>_*.jpg / <camera>.mp4), or pass --board-images")
    media = {p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in (*IMAGE_SUFFIXES, *VIDEO_SUFFIXES)}
    out = {}
    for cam in cameras:
        found = sorted(p for p in media if _named(p, cam) or any(_named(d, cam) for d in p.relative_to(folder).parents
                                                                 if d != Path(".")))
        if not found:
            raise MissingInputError(f"no board images or video of camera {cam}", folder,
                                    f"add a folder int_{cam}_img/ of board images, or {cam}_*.jpg, or {cam}.mp4")
        out[cam] = found
    return out


def _video_step(video: VideoSource, every_s: float) -> int:
    return max(1, round(every_s * video.fps))


def board_frame_count(paths: Sequence[Path], every_s: float = 0.5) -> int:
    """How many images :func:`board_frames` yields for ``paths``."""
    n = 0
    for path in paths:
        if path.suffix.lower() in VIDEO_SUFFIXES:
            video = VideoSource(path)
            n += -(-video.n_frames // _video_step(video, every_s))
        else:
            n += 1
    return n


def board_frames(paths: Sequence[Path], every_s: float = 0.5) -> Iterator[tuple[str, NDArray[np.uint8]]]:
    """(source, grey image) of each image, and of one frame every ``every_s`` seconds of each video.

    The source names a video's frame as ``cam01.mp4#120``.
    """
    for path in paths:
        if path.suffix.lower() in VIDEO_SUFFIXES:
            video = VideoSource(path)
            for i, rgb in video.frames(np.arange(0, video.n_frames, _video_step(video, every_s))):
                yield f"{path.name}#{i}", np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), np.uint8)
            continue
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise FileFormatError("OpenCV cannot read this image", path, "convert it to JPEG or PNG")
        yield path.name, np.asarray(gray, np.uint8)
