"""Frame sources (videos, image folders) and the session layout on disk.

A **session** is one folder per recording::

    session/
      calibration.toml        the cameras (any format read_calibration knows; or one file in calibration/)
      videos/<camera>.mp4     one video per camera (any OpenCV-readable container) — or
      images/<camera>/*.jpg   one image folder per camera (sorted by name; frame i = i-th file)
      detections/<camera>/<key>/frames_<first>_<last>.npz
                              the detection cache (see polypose.io.detection_cache), written by polypose

Camera names are the video stems / image folder names and must match the calibration's camera names.
Frames are numbered from 0 in every camera; cameras are assumed synchronised frame by frame.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from ..errors import FileFormatError, MissingInputError

if TYPE_CHECKING:
    from ..camera import Rig

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
STILL_NUMBER_STEP = 30
"""Numbered images further apart than this are stills (see ``ImageFolderSource.looks_like_stills``)."""


@dataclass(frozen=True)
class FrameRange:
    """Frames ``start, start + step, ...`` below ``stop`` (None = to the end), as parsed from ``a:b:s``."""

    start: int = 0
    stop: int | None = None
    step: int = 1

    @classmethod
    def parse(cls, text: str | None) -> FrameRange:
        """``"a:b:s"``, ``"a:b"``, ``"a:"``, ``":b"`` or ``""`` → FrameRange; ValueError on anything else."""
        if not text:
            return cls()
        m = re.fullmatch(r"\s*(\d*)\s*(?::\s*(\d*)\s*(?::\s*(\d*)\s*)?)?", text)
        if m is None:
            raise ValueError(f"--frames must look like start:stop:step (e.g. 0:100:2), got {text!r}")
        start, stop, step = (int(g) if g else None for g in m.groups())
        if ":" not in text:  # a single number means that frame only
            return cls(start or 0, (start or 0) + 1, 1)
        if step == 0:
            raise ValueError("--frames: step must be ≥ 1")
        return cls(start or 0, stop, step or 1)

    def indices(self, n_frames: int) -> NDArray[np.int64]:
        """Frame numbers of this range in a source of ``n_frames`` frames."""
        stop = n_frames if self.stop is None else min(self.stop, n_frames)
        return np.arange(self.start, stop, self.step, dtype=np.int64)


class VideoSource:
    """Frames of one video file, decoded with OpenCV, as RGB uint8 (H, W, 3)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise MissingInputError("video not found", self.path, "check the path")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise FileFormatError("OpenCV cannot open this video", self.path,
                                  "re-encode it to H.264 MP4, e.g. ffmpeg -i IN -c:v libx264 OUT.mp4")
        self.n_frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.image_size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self.fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
        cap.release()
        if self.n_frames <= 0 or min(self.image_size) <= 0:
            raise FileFormatError("the video reports no frames", self.path, "re-encode it (ffmpeg -i IN OUT.mp4)")

    @property
    def name(self) -> str:
        """The camera name: the file stem."""
        return self.path.stem

    def frames(self, indices: Sequence[int] | NDArray[np.int64]) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        """Yield (frame number, RGB image) for increasing ``indices``, decoding forward and grabbing over gaps."""
        cap = cv2.VideoCapture(str(self.path))
        try:
            pos = 0
            for idx in indices:
                idx = int(idx)
                if idx < pos or idx - pos > 100:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, idx)
                    pos = idx
                while pos < idx:
                    cap.grab()
                    pos += 1
                ok, bgr = cap.read()
                pos += 1
                if not ok:
                    return  # containers often over-report their frame count by one or two
                yield idx, np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.uint8)
        finally:
            cap.release()


class ImageFolderSource:
    """Frames of one camera as a folder of images, frame i = the i-th file in name order."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES) \
            if self.path.is_dir() else []
        if not self.files:
            raise MissingInputError("no images in this folder", self.path,
                                    f"put one image per frame ({', '.join(IMAGE_SUFFIXES)}) there")
        first = self._read(self.files[0])
        self.n_frames = len(self.files)
        self.image_size = (first.shape[1], first.shape[0])
        self.fps = 30.0

    @property
    def name(self) -> str:
        """The camera name: the folder name."""
        return self.path.name

    @property
    def looks_like_stills(self) -> bool:
        """Whether the images are stills rather than a video's frames: one image, or numbered far apart.

        The numbers are the last integer in each name (``00_03_00000168.jpg`` → 168); images whose numbers step
        by more than ``STILL_NUMBER_STEP`` somewhere (a second at 30 frames/s) were not taken one frame apart.
        Names without numbers say nothing: such a folder is taken for a video.
        """
        if self.n_frames == 1:
            return True
        numbers = self.numbers()
        if any(n is None for n in numbers):
            return False
        steps = np.diff(np.asarray(numbers, np.int64))
        return bool((np.abs(steps) > STILL_NUMBER_STEP).any())

    def numbers(self) -> list[int | None]:
        """The last integer in each image's name (None where it has none), in frame order."""
        found = [re.findall(r"\d+", p.stem) for p in self.files]
        return [int(n[-1]) if n else None for n in found]

    def _read(self, path: Path) -> NDArray[np.uint8]:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FileFormatError("cannot read this image", path, "replace or remove the file")
        return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.uint8)

    def frames(self, indices: Sequence[int] | NDArray[np.int64]) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        """Yield (frame number, RGB image)."""
        for idx in indices:
            yield int(idx), self._read(self.files[int(idx)])


FrameSource = VideoSource | ImageFolderSource


def open_source(path: str | Path) -> FrameSource:
    """A video file or an image folder."""
    path = Path(path)
    if path.is_dir():
        return ImageFolderSource(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise FileFormatError(f"not a video ({', '.join(VIDEO_SUFFIXES)}) or an image folder", path,
                              "pass a video file, a folder of images, or a session folder")
    return VideoSource(path)


@dataclass(frozen=True)
class Session:
    """The cameras of one recording: their sources (in camera-name order) and where polypose keeps its files."""

    root: Path
    sources: tuple[FrameSource, ...]
    calibration: Path | None

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Camera names, in source order."""
        return tuple(s.name for s in self.sources)

    @property
    def detections_dir(self) -> Path:
        """``<root>/detections``: the detection cache."""
        return self.root / "detections"

    @property
    def images(self) -> bool:
        """Every camera is an image folder."""
        return bool(self.sources) and all(isinstance(s, ImageFolderSource) for s in self.sources)

    def numbering_mismatches(self) -> list[str]:
        """One line per image folder whose images are numbered otherwise than the first camera's.

        Images are paired across cameras by their order in each folder; numbers in the names that disagree (a
        folder with another frame, or a frame missing) mean the pairs may show different moments.
        """
        folders = [s for s in self.sources if isinstance(s, ImageFolderSource)]
        if len(folders) < 2 or len(folders) != len(self.sources):
            return []
        first = folders[0].numbers()
        out = []
        for src in folders[1:]:
            mine = src.numbers()
            bad = [i for i, (a, b) in enumerate(zip(first, mine, strict=False)) if a is not None and a != b]
            if bad:
                i = bad[0]
                out.append(f"{src.name}: image {i + 1} is {src.files[i].name} where {folders[0].name}'s is "
                           f"{folders[0].files[i].name} — images are paired by their order in each folder")
        return out

    @property
    def stills(self) -> bool:
        """Every camera is an image folder of stills (:attr:`ImageFolderSource.looks_like_stills`), not a video."""
        return bool(self.sources) and all(isinstance(s, ImageFolderSource) and s.looks_like_stills
                                          for s in self.sources)

    def size_mismatches(self, rig: Rig) -> list[str]:
        """One line per camera whose video's image size is not its calibration's (a different resolution or crop).

        The Pose2Sim demo has two: Demo_SinglePerson's cam01 and cam02 are 1080 px wide, the Qualisys calibration
        (shared with Demo_MultiPerson, whose videos are 1088 wide) says 1088.
        """
        out = []
        for src in self.sources:
            if src.name not in rig.names:
                continue
            cam = rig[rig.names.index(src.name)]
            if tuple(cam.image_size) != tuple(src.image_size):
                w, h = src.image_size
                cw, ch = cam.image_size
                how = ("scaled: the intrinsics hold at the calibration's resolution only"
                       if abs(w / cw - h / ch) < 1e-3 else
                       "not in proportion (cropped?): the principal point may be off by up to the difference")
                out.append(f"{src.name}: the video is {w}x{h} px, its calibration says {cw}x{ch} px — {how}")
        return out

    def subset(self, cameras: Sequence[str]) -> Session:
        """The same session restricted to the named cameras, in the given order."""
        by_name = {s.name: s for s in self.sources}
        missing = [c for c in cameras if c not in by_name]
        if missing:
            raise MissingInputError(f"no camera {missing[0]!r} in this session", self.root,
                                    f"choose among {', '.join(by_name)}")
        return Session(self.root, tuple(by_name[c] for c in cameras), self.calibration)


def find_calibration(root: Path) -> Path | None:
    """``root/calibration.*``, else the one calibration file in ``root/calibration/`` (toml before qca), else None."""
    direct = sorted(p for p in root.glob("calibration.*") if p.is_file())
    if direct:
        return direct[0]
    folder = root / "calibration"
    if folder.is_dir():
        for pattern in ("*.toml", "*.qca.txt", "*.json"):
            hits = sorted(folder.glob(pattern))
            if hits:
                return hits[0]
    return None


def open_session(inputs: Sequence[str | Path]) -> Session:
    """A session from one session folder, or from several videos / image folders (one per camera).

    With loose videos (or a folder holding them), the session root is their common folder (its parent when that
    folder is ``videos``).
    """
    paths = [Path(p) for p in inputs]
    if not paths:
        raise ValueError("give a session folder or at least one video")
    if len(paths) == 1 and paths[0].is_dir() and ((paths[0] / "videos").is_dir() or (paths[0] / "images").is_dir()):
        root = paths[0]
        vids = sorted(p for p in (root / "videos").glob("*") if p.suffix.lower() in VIDEO_SUFFIXES) \
            if (root / "videos").is_dir() else []
        folders = sorted(p for p in (root / "images").glob("*") if p.is_dir()) if (root / "images").is_dir() else []
        members = vids or folders
        if not members:
            raise MissingInputError("the session has no videos or image folders", root,
                                    "put one video per camera in videos/ or one image folder per camera in images/")
        return Session(root, tuple(open_source(p) for p in members), find_calibration(root))
    if len(paths) == 1 and paths[0].is_dir():  # a folder of videos (a session's videos/, or videos alone)
        loose = sorted(p for p in paths[0].glob("*") if p.suffix.lower() in VIDEO_SUFFIXES)
        if loose:
            paths = loose
    for p in paths:
        if not p.exists():
            raise MissingInputError("no such video, image folder or session", p, "check the path")
    parent = _common_parent(paths)
    root = parent.parent if parent.name in ("videos", "images") else parent
    sources = tuple(open_source(p) for p in paths)
    names = [s.name for s in sources]
    if len(set(names)) != len(names):
        raise FileFormatError("two cameras have the same name", paths[0], "name each video or folder after its camera")
    return Session(root, sources, find_calibration(root))


def _common_parent(paths: Sequence[Path]) -> Path:
    parents = [p.absolute().parent for p in paths]  # not resolve(): a symlinked video belongs where it is linked
    common = parents[0]
    while not all(common in (q, *q.parents) for q in parents):
        common = common.parent
    return common
