"""Detect everyone in every camera of a session, through the detection cache, optionally one process per camera.

:func:`detect_session` is the entry point: it returns :class:`SessionDetections` (per camera arrays, and
``to_detections2d()`` for the rest of polypose). Finished chunks of frames are stored as they complete, so an
interrupted run resumes where it stopped; each chunk's tracking state is stored with it, so a resumed run
continues the same tracks and equals an uninterrupted one (caches from before that restart tracking there).
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..conventions import FloatArray
from ..detections import Detections2D
from ..io.detection_cache import CacheKey, merge_chunks
from ..io.video import FrameRange, FrameSource, Session, open_source
from ..match.appearance import N_BINS, PARTS, describe_people
from ..skeleton import BLAZEPOSE33, Skeleton
from .blazepose import LANDMARK_SIZE, N_BODY, BlazePoseOptions, BlazePoseTracker, FramePeople
from .models import fetch_models

ProgressFn = Callable[[str, int, int], None]
"""progress(camera, frames done, frames total)"""

STILL_PASSES = 2
"""Landmark passes on a still (each crops the ROI the previous one found; the detector runs before the first)."""


@dataclass(frozen=True, eq=False)
class CameraDetections:
    """One camera's BlazePose output over its frames (shapes: T frames, P person slots).

    Attributes
    ----------
    name : str
    image_size : (w, h)
    frames : (T,) int64
    keypoints : (T, P, 33, 2) px, NaN padding
    visibility : (T, P, 33) in [0, 1]
    presence : (T, P)
    track_id : (T, P) int64, -1 padding
    world_m : (T, P, 33, 3) m, hip-centred, the model's own 3D estimate
    roi : (T, P, 4) crop centre x, y (continuous px), side px, angle rad
    masks : (T, P, 256, 256) uint8 or None
    appearance : (T, P, parts, bins)
        Colour histograms of the body parts (``polypose.match.appearance``), NaN for parts not seen.
    timings_s : dict
        Seconds spent in decode / detector / landmarks in this run (cached frames cost nothing).
    recovered : (T, P) bool or None
        Slots filled by cross-view recovery (``polypose.detect.recover``) rather than by this camera's detector.
    """

    name: str
    image_size: tuple[int, int]
    frames: NDArray[np.int64]
    keypoints: FloatArray
    visibility: FloatArray
    presence: FloatArray
    track_id: NDArray[np.int64]
    world_m: FloatArray
    roi: FloatArray
    masks: NDArray[np.uint8] | None
    appearance: FloatArray
    timings_s: dict[str, float] = field(default_factory=dict)
    recovered: NDArray[np.bool_] | None = None

    @property
    def n_people(self) -> NDArray[np.int64]:
        """(T,) people found per frame."""
        return np.asarray((self.track_id >= 0).sum(axis=1), dtype=np.int64)


def _frame_arrays(frames: list[int], found: list[FramePeople], masks: bool) -> dict[str, NDArray[np.generic]]:
    n, P = len(frames), max([len(f.people) for f in found] + [1])
    a: dict[str, NDArray[np.generic]] = {
        "frames": np.asarray(frames, np.int64),
        "keypoints": np.full((n, P, N_BODY, 2), np.nan, np.float32),
        "visibility": np.zeros((n, P, N_BODY), np.float32),
        "presence": np.zeros((n, P), np.float32),
        "track_id": np.full((n, P), -1, np.int64),
        "world_m": np.full((n, P, N_BODY, 3), np.nan, np.float32),
        "roi": np.full((n, P, 4), np.nan, np.float32),
        "appearance": np.full((n, P, len(PARTS), N_BINS), np.nan, np.float32),
    }
    if masks:
        a["masks"] = np.zeros((n, P, LANDMARK_SIZE, LANDMARK_SIZE), np.uint8)
    for i, fp in enumerate(found):
        for p, (tid, person) in enumerate(zip(fp.track_ids, fp.people, strict=True)):
            a["keypoints"][i, p], a["visibility"][i, p] = person.keypoints, person.visibility
            a["presence"][i, p], a["track_id"][i, p], a["world_m"][i, p] = person.presence, tid, person.world
            r = person.roi
            a["roi"][i, p] = (r.cx, r.cy, r.size, r.angle)
            if fp.appearance is not None:
                a["appearance"][i, p] = fp.appearance[p]
            if masks:
                a["masks"][i, p] = person.mask
    return a


def detect_camera(source: FrameSource, frames: FrameRange | None = None, options: BlazePoseOptions | None = None,
                  cache_dir: Path | None = None, masks: bool = False, progress: ProgressFn | None = None,
                  chunk_frames: int = 50, stills: bool = False) -> CameraDetections:
    """BlazePose on the chosen frames of one camera; stored per chunk under ``cache_dir`` (None = no cache).

    Parameters
    ----------
    source : VideoSource or ImageFolderSource
    frames : FrameRange
        Which frames (default all).
    cache_dir : Path or None
        The session's ``detections/`` folder.
    masks : bool
        Also keep each person's 256x256 segmentation crop (64 KiB per person and frame).
    chunk_frames : int
        Frames per stored chunk (what an interruption can lose at most).
    stills : bool
        The frames are not a video: each is detected on its own (the detector, then two landmark passes, as
        :func:`~polypose.detect.blazepose.detect_image` does), nobody is tracked from one to the next.
    """
    options = options or BlazePoseOptions()
    frames = frames or FrameRange()
    wanted = frames.indices(source.n_frames)
    key = None
    if cache_dir is not None:
        opt_key = f"{options.key()}_m{int(masks)}_stride{frames.step}" + ("_stills" if stills else "")
        key = CacheKey.for_source(cache_dir, source.name, source.path, opt_key)
    done = key.done_frames() if key is not None else set()
    todo = np.array([f for f in wanted if int(f) not in done], dtype=np.int64)
    timings = {"decode": 0.0, "detector": 0.0, "landmarks": 0.0}
    chunks: list[dict[str, NDArray[np.generic]]] = []
    if len(todo):
        tracker = BlazePoseTracker(replace(options, detect_interval=STILL_PASSES) if stills else options)
        resume = key.tracker_state_after(int(todo[0]) - frames.step) if key is not None and not stills else None
        if resume is not None:  # continue the interrupted run's tracks: the result equals an uninterrupted run
            tracker.restore(resume)
        chunks = _run_frames(source, todo, tracker, key, masks, chunk_frames, timings, progress, len(wanted),
                             len(wanted) - len(todo), frames.step, stills)
        timings.update(tracker.timings_s)
    elif progress is not None:
        progress(source.name, len(wanted), len(wanted))
    arrays = key.load() if key is not None else merge_chunks(chunks)
    if arrays:
        sel = np.isin(arrays["frames"], wanted)
        arrays = {k: v[sel] for k, v in arrays.items()}
    else:
        arrays = _frame_arrays([], [], masks)
    return CameraDetections(source.name, source.image_size, arrays["frames"].astype(np.int64),
                            arrays["keypoints"].astype(float), arrays["visibility"].astype(float),
                            arrays["presence"].astype(float), arrays["track_id"].astype(np.int64),
                            arrays["world_m"].astype(float), arrays["roi"].astype(float),
                            arrays.get("masks") if masks else None,  # type: ignore[arg-type]
                            arrays["appearance"].astype(float), timings)


def _run_frames(source: FrameSource, todo: NDArray[np.int64], tracker: BlazePoseTracker, key: CacheKey | None,
                masks: bool, chunk_frames: int, timings: dict[str, float], progress: ProgressFn | None,
                total: int, already: int, step: int, stills: bool = False) -> list[dict[str, NDArray[np.generic]]]:
    chunks, frames, found = [], [], []
    prev = None
    t0 = time.perf_counter()
    for idx, rgb in source.frames(todo):
        timings["decode"] += time.perf_counter() - t0
        if stills or (prev is not None and idx != prev + step):
            tracker.reset()  # a still, or a gap (cached frames in between): start tracking afresh
        prev = idx
        for _ in range(STILL_PASSES if stills else 1):
            people = tracker.process(rgb)
        if people.people:
            people.appearance = describe_people(rgb, np.array([q.keypoints for q in people.people]),
                                                np.array([q.visibility for q in people.people]), BLAZEPOSE33)
        found.append(people)
        frames.append(idx)
        if len(frames) == chunk_frames:
            if key is not None:
                key.write_tracker_state(frames[-1], tracker.state())
            chunks.append(_flush(frames, found, masks, key))
            frames, found = [], []
        if progress is not None:
            progress(source.name, already + sum(len(c["frames"]) for c in chunks) + len(frames), total)
        t0 = time.perf_counter()
    if frames:
        if key is not None:
            key.write_tracker_state(frames[-1], tracker.state())
        chunks.append(_flush(frames, found, masks, key))
    return chunks


def _flush(frames: list[int], found: list[FramePeople], masks: bool, key: CacheKey | None
           ) -> dict[str, NDArray[np.generic]]:
    arrays = _frame_arrays(frames, found, masks)
    if key is not None:
        key.write_chunk(arrays)
    return arrays


@dataclass(frozen=True, eq=False)
class SessionDetections:
    """Every camera's detections of a session, in camera order."""

    cameras: tuple[CameraDetections, ...]

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Camera names."""
        return tuple(c.name for c in self.cameras)

    @property
    def skeleton(self) -> Skeleton:
        """The joint set of the 2D detections (BlazePose's 33)."""
        return BLAZEPOSE33

    @property
    def frames(self) -> NDArray[np.int64]:
        """The union of the cameras' frame numbers, sorted."""
        got = np.unique(np.concatenate([c.frames for c in self.cameras])) if self.cameras else np.zeros(0, int)
        return got.astype(np.int64)

    def to_detections2d(self) -> Detections2D:
        """BLAZEPOSE33 ``Detections2D`` over the union of frames, visibility as confidence, per-camera track ids."""
        return self._dense(self.frames)

    def chunks(self, size: int) -> Iterator[Detections2D]:
        """``to_detections2d`` a chunk of ``size`` frames at a time (what ``reconstruct_detections`` reads).

        A long session then never holds its dense (camera, frame, person, joint) arrays whole.
        """
        frames = self.frames
        for s in range(0, len(frames), max(size, 1)):
            yield self._dense(frames[s:s + size])

    def _dense(self, frames: NDArray[np.int64]) -> Detections2D:
        P = max([c.track_id.shape[1] for c in self.cameras] + [1])
        C, T = len(self.cameras), len(frames)
        kp = np.full((C, T, P, N_BODY, 2), np.nan)
        app = np.full((C, T, P, len(PARTS), N_BINS), np.nan)
        conf = np.zeros((C, T, P, N_BODY))
        ids = np.full((C, T, P), -1, np.int64)
        for ci, cam in enumerate(self.cameras):
            mine = np.isin(cam.frames, frames)
            ti = np.searchsorted(frames, cam.frames[mine])
            p = cam.track_id.shape[1]
            kp[ci, ti, :p], conf[ci, ti, :p], ids[ci, ti, :p] = cam.keypoints[mine], cam.visibility[mine], \
                cam.track_id[mine]
            app[ci, ti, :p] = cam.appearance[mine]
        conf[~np.isfinite(kp).all(-1)] = 0.0
        return Detections2D(BLAZEPOSE33, self.camera_names, frames.astype(np.int64), kp, conf, ids, app)

    def anyone(self) -> bool:
        """Whether any camera found anybody in any frame."""
        return any(bool((c.visibility[c.track_id >= 0] > 0).any()) for c in self.cameras)

    def summary(self) -> dict[str, dict[str, object]]:
        """What was found per camera, as plain JSON-ready values.

        Per camera: ``frames``, ``people_per_frame`` (count per frame), ``people_histogram`` (frames with 0, 1,
        2, ... people), ``mean_confidence`` (mean visibility over found people's joints).
        """
        out: dict[str, dict[str, object]] = {}
        for cam in self.cameras:
            n = cam.n_people
            vis = cam.visibility[cam.track_id >= 0]
            out[cam.name] = {"frames": len(cam.frames), "people_per_frame": [int(v) for v in n],
                             "people_histogram": [int(v) for v in np.bincount(n)] if len(n) else [],
                             "mean_confidence": round(float(vis.mean()), 4) if vis.size else 0.0}
        return out


def _worker(args: tuple[Path, FrameRange, BlazePoseOptions, Path | None, bool, object, bool]) -> CameraDetections:
    path, frames, options, cache_dir, masks, q, stills = args

    def report(name: str, done: int, total: int) -> None:
        q.put((name, done, total))  # type: ignore[attr-defined]

    return detect_camera(open_source(path), frames, options, cache_dir, masks, report, stills=stills)


def detect_session(session: Session, frames: FrameRange | None = None, options: BlazePoseOptions | None = None,
                   masks: bool = False, workers: int = 1, progress: ProgressFn | None = None,
                   use_cache: bool = True, stills: bool = False) -> SessionDetections:
    """Detect everyone in every camera of ``session``; ``workers`` > 1 runs cameras in parallel processes.

    Each worker process loads its own models with ``options.num_threads`` LiteRT threads; on 2 cores, 2 workers
    with 1 thread each is the fastest layout measured (see bench/bench_detect.py). ``stills``: see
    :func:`detect_camera`.
    """
    cache = session.detections_dir if use_cache else None
    if workers <= 1 or len(session.sources) == 1:
        return SessionDetections(tuple(detect_camera(s, frames, options, cache, masks, progress, stills=stills)
                                       for s in session.sources))
    options = options or BlazePoseOptions()
    fetch_models()  # once, here, rather than racing in every worker
    ctx = mp.get_context("spawn")  # LiteRT and OpenCV threads do not survive fork
    with ctx.Manager() as manager:
        q = manager.Queue()
        jobs = [(s.path, frames or FrameRange(), options, cache, masks, q, stills) for s in session.sources]
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
            futures = [pool.submit(_worker, job) for job in jobs]
            while not all(f.done() for f in futures):
                _drain(q, progress, timeout=0.2)
            _drain(q, progress, timeout=0.0)
            return SessionDetections(tuple(f.result() for f in futures))


def _drain(q: object, progress: ProgressFn | None, timeout: float) -> None:
    while True:
        try:
            item = q.get(timeout=timeout) if timeout else q.get_nowait()  # type: ignore[attr-defined]
        except queue.Empty:
            return
        if progress is not None:
            progress(*item)
        timeout = 0.0
