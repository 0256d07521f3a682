"""Reading and writing 2D detections: OpenPose JSON (read/write), the Shelf BODY25 text files (joint candidates).

The value type they read into is :class:`polypose.detections.Detections2D`; the Shelf candidates are grouped into
people by :func:`polypose.match.paf.candidates_to_detections`.

OpenPose JSON: one file per frame, ``{"people": [{"pose_keypoints_2d": [x0, y0, c0, x1, ...],
"person_id": [id]}]}``; a joint OpenPose did not find is (0, 0, 0). The layout (BODY25, COCO17,
BLAZEPOSE33) is told by the number of keypoints unless given.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import FloatArray, check_shape
from ..detections import Detections2D, stack_people
from ..errors import FileFormatError, MissingInputError
from ..skeleton import BLAZEPOSE33, BODY25, BODY25_PAF_PAIRS, COCO17, Skeleton

_BY_COUNT = {len(s): s for s in (BODY25, COCO17, BLAZEPOSE33)}


# --- OpenPose JSON --------------------------------------------------------------------------------------
def _frame_number(path: Path, fallback: int) -> int:
    digits = re.findall(r"\d+", path.stem)
    return int(digits[-1]) if digits else fallback


def _openpose_files(folder: Path) -> list[Path]:
    files = sorted(folder.glob("*.json"), key=lambda f: (_frame_number(f, 0), f.name))
    if not files:
        raise MissingInputError("no OpenPose .json files", folder, "point to a folder of per-frame JSON files")
    return files


def _read_openpose_files(files: Sequence[Path], skeleton: Skeleton | None, first_index: int = 0
                         ) -> tuple[NDArray[np.int64], FloatArray, FloatArray, NDArray[np.int64], Skeleton | None]:
    """Frames, keypoints (T, P, J, 2), confidence and ids of ``files``.

    The skeleton is told by the first person when ``skeleton`` is None (None back when nobody is in them).
    """
    per_frame, frames = [], []
    for i, f in enumerate(files):
        try:
            people = json.loads(f.read_text())["people"]
            flat = [np.asarray(p["pose_keypoints_2d"], float).reshape(-1, 3) for p in people]
            ids = [int((p.get("person_id") or [-1])[0]) for p in people]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"not an OpenPose JSON file ({exc})", f,
                                  "expected people[].pose_keypoints_2d") from exc
        for arr in flat:
            if skeleton is None:
                if len(arr) not in _BY_COUNT:
                    raise FileFormatError(f"{len(arr)} keypoints per person: unknown layout", f,
                                          "pass the skeleton (BODY25, COCO17, BLAZEPOSE33) explicitly")
                skeleton = _BY_COUNT[len(arr)]
            if len(arr) != len(skeleton):
                raise FileFormatError(f"{len(arr)} keypoints per person, expected {len(skeleton)} ({skeleton.name})", f,
                                      "all files of a camera must use one layout")
        per_frame.append([(_xy(a), np.where(a[:, 2] > 0, a[:, 2], 0.0), pid) for a, pid in zip(flat, ids, strict=True)])
        frames.append(_frame_number(f, first_index + i))
    kp, conf, ids_arr = stack_people(per_frame, len(skeleton or BODY25))
    return np.asarray(frames, dtype=np.int64), kp, conf, ids_arr, skeleton


def read_openpose_folder(folder: str | Path, skeleton: Skeleton | None = None
                         ) -> tuple[NDArray[np.int64], FloatArray, FloatArray, NDArray[np.int64], Skeleton]:
    """Read one camera's folder of OpenPose JSON files (sorted by the last number in the file name).

    Returns
    -------
    frames (T,), keypoints (T, P, J, 2) px, confidence (T, P, J), person ids (T, P), skeleton
    """
    frames, kp, conf, ids, skel = _read_openpose_files(_openpose_files(Path(folder)), skeleton)
    return frames, kp, conf, ids, skel or BODY25


def _xy(a: FloatArray) -> FloatArray:
    xy = a[:, :2].copy()
    xy[a[:, 2] <= 0] = np.nan
    return xy


class OpenPoseStream:
    """Synchronised OpenPose JSON folders (one per camera), read a chunk of frames at a time.

    Long sessions (tens of thousands of frames) are reconstructed from it in memory bounded by the chunk, not
    the session (``reconstruct_detections`` takes it where it takes a ``Detections2D``). The file lists and
    frame numbers are checked when it is made; the files themselves are parsed as the chunks are asked for.
    """

    def __init__(self, folders: Sequence[str | Path], camera_names: Sequence[str], skeleton: Skeleton | None = None):
        if len(folders) != len(camera_names):
            raise ValueError(f"{len(folders)} folders for {len(camera_names)} camera names")
        self.camera_names = tuple(camera_names)
        self._files = [_openpose_files(Path(f)) for f in folders]
        self.frames = np.array([_frame_number(f, i) for i, f in enumerate(self._files[0])], np.int64)
        for folder, files in zip(folders, self._files, strict=True):
            numbers = np.array([_frame_number(f, i) for i, f in enumerate(files)], np.int64)
            if not np.array_equal(numbers, self.frames):
                raise FileFormatError(f"has {len(numbers)} frames, the first camera {len(self.frames)}", folder,
                                      "every camera needs the same frames (synchronised videos)")
        self.skeleton = skeleton or self._first_layout()

    def _first_layout(self) -> Skeleton:
        """The layout of the first person in any file (BODY25 when nobody is anywhere)."""
        for files in self._files:
            for f in files:
                skel = _read_openpose_files([f], None)[4]
                if skel is not None:
                    return skel
        return BODY25

    def __len__(self) -> int:
        return len(self.frames)

    def chunks(self, size: int) -> Iterator[Detections2D]:
        """Consecutive Detections2D of at most ``size`` frames each, in order."""
        for s in range(0, len(self.frames), max(size, 1)):
            parts = [_read_openpose_files(files[s:s + size], self.skeleton, s) for files in self._files]
            P = max(max(g[1].shape[1] for g in parts), 1)
            n, J = len(parts[0][0]), len(self.skeleton)
            kp = np.full((len(parts), n, P, J, 2), np.nan)
            conf = np.zeros(kp.shape[:-1])
            ids = np.full(kp.shape[:3], -1, dtype=np.int64)
            for c, g in enumerate(parts):
                p = g[1].shape[1]
                kp[c, :, :p], conf[c, :, :p], ids[c, :, :p] = g[1], g[2], g[3]
            yield Detections2D(self.skeleton, self.camera_names, self.frames[s:s + n], kp, conf, ids)

    def read_all(self) -> Detections2D:
        """Every frame in one Detections2D."""
        return next(self.chunks(len(self.frames)))


def read_openpose_cameras(folders: Sequence[str | Path], camera_names: Sequence[str],
                          skeleton: Skeleton | None = None) -> Detections2D:
    """Read one OpenPose JSON folder per camera into a Detections2D (frames must agree across cameras)."""
    return OpenPoseStream(folders, camera_names, skeleton).read_all()


def write_openpose_folder(folder: str | Path, frames: ArrayLike, keypoints: ArrayLike, confidence: ArrayLike,
                          person_ids: ArrayLike | None = None, prefix: str = "") -> list[Path]:
    """Write (T, P, J, 2) keypoints and (T, P, J) confidences as one OpenPose JSON per frame.

    Missing joints are written as (0, 0, 0); empty person slots are skipped. Files are named
    ``{prefix}{frame:012d}_keypoints.json``, OpenPose's own pattern.
    """
    kp = check_shape("keypoints", keypoints, (None, None, None, 2))
    conf = check_shape("confidence", confidence, kp.shape[:-1])
    frames_arr = np.asarray(frames, dtype=np.int64)
    ids = np.full(kp.shape[:2], -1) if person_ids is None else np.asarray(person_ids)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for t, frame in enumerate(frames_arr):
        people = []
        for p in range(kp.shape[1]):
            ok = (conf[t, p] > 0) & np.isfinite(kp[t, p]).all(-1)
            if not ok.any():
                continue
            flat = np.where(ok[:, None], np.column_stack([kp[t, p], conf[t, p]]), 0.0)
            people.append({"person_id": [int(ids[t, p])], "pose_keypoints_2d": np.round(flat, 4).ravel().tolist()})
        path = folder / f"{prefix}{int(frame):012d}_keypoints.json"
        path.write_text(json.dumps({"version": 1.3, "people": people}))
        written.append(path)
    return written


# --- Shelf BODY25 text: joint candidates and part-affinity scores ---------------------------------------
@dataclass(frozen=True)
class JointCandidates:
    """Ungrouped per-joint detections of one camera with OpenPose part-affinity scores.

    Attributes
    ----------
    skeleton : Skeleton (BODY25)
    frames : (T,) int
    joints : list over T of list over J of (n_j, 3) arrays: x px, y px, score
    paf : list over T of list over the 26 BODY25_PAF_PAIRS of (n_a, n_b) score matrices
    """

    skeleton: Skeleton
    frames: NDArray[np.int64]
    joints: list[list[FloatArray]]
    paf: list[list[FloatArray]]


def read_shelf_candidates(path: str | Path, image_size: tuple[int, int], first_frame: int = 0) -> JointCandidates:
    """Read a 4D-Association detection text file (header ``4 T`` = BODY25, T frames).

    Per frame: for each of the 25 joints a count n and 3 rows of n values (x, y normalised to [0, 1],
    score), then the 26 PAF matrices n_a x n_b in OpenPose's BODY25 limb order. x, y are scaled by
    (w - 1, h - 1) to pixels.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingInputError("file not found", path, "check the path")
    try:  # (inside: a binary file fails to decode, a ValueError too)
        tokens = path.read_text().split()
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"not a text detection file ({exc})", path, "pass a 4D-Association .txt file") from exc
    scale = np.array([image_size[0] - 1, image_size[1] - 1, 1.0])
    try:
        if int(tokens[0]) != 4:
            raise ValueError(f"skeleton type {tokens[0]}, only 4 (BODY25) is supported")
        n_frames = int(tokens[1])
        values = np.asarray(tokens[2:], float)
        i = 0
        joints_all, paf_all = [], []
        for _ in range(n_frames):
            joints = []
            for _j in range(25):
                n = int(values[i])
                joints.append(values[i + 1 : i + 1 + 3 * n].reshape(3, n).T * scale)
                i += 1 + 3 * n
            pafs = []
            for a, b in BODY25_PAF_PAIRS:
                na, nb = len(joints[a]), len(joints[b])
                pafs.append(values[i : i + na * nb].reshape(na, nb))
                i += na * nb
            joints_all.append(joints)
            paf_all.append(pafs)
        if i != len(values):
            raise ValueError(f"{len(values) - i} values left after {n_frames} frames")
    except (IndexError, ValueError) as exc:
        raise FileFormatError(f"not a BODY25 detection text file ({exc})", path,
                              "expected the 4D Association format: '4 T' then per-frame joints and PAFs") from exc
    frames = np.arange(first_frame, first_frame + n_frames, dtype=np.int64)
    return JointCandidates(BODY25, frames, joints_all, paf_all)


