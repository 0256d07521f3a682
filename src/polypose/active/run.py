"""The agent on a user's session: the views it picks per time step, the people fused from them, the work saved.

What ``polypose active run`` does, as library functions:

- ``run_on_session``: videos or image folders with a calibration. The detector (BlazePose) runs only on the views
  the agent visits — every view of the first time-freeze (to find the people), then the agent's few per time
  step — which is the point: ``ActiveRun.detector_views`` against ``all_views``.
- ``run_on_detections``: detections computed before (OpenPose JSON folders per camera, Shelf / 4D Association
  text files, ``polypose detect``'s cache): the same, with nothing left to save but the matching and triangulation.
- ``run_on_sim_session``: a session written by ``polypose sim``, scored on its ground truth.

The written reconstruction is in the detector's skeleton (``polypose.active.live.full_reconstruction``): joints
triangulated in a time step are TRIANGULATED, carried over from an earlier one INTERPOLATED, never triangulated
MISSING.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..camera import Rig
from ..detections import Detections2D
from ..reconstruction import JointStatus, Reconstruction

__all__ = ["ActiveRun", "run_on_detections", "run_on_session", "run_on_sim_session"]


@dataclass(frozen=True)
class ActiveRun:
    """The agent's reconstruction of a session and what it looked at."""

    reconstruction: Reconstruction
    cameras: list[list[str]]  # per time step, the cameras chosen (names), in the order chosen
    completed: list[bool]  # per time step, whether every joint of everyone was seen twice before the budget ran out
    mean_cameras: float
    detector_views: int = 0  # views the detector ran on (recorded detections: the views the agent read)
    all_views: int = 0  # cameras x time steps
    seconds: dict[str, float] = field(default_factory=dict)  # wall time: detector, agent (+ matching, fusion)
    detector_ran: bool = False  # the detector ran here (videos), rather than detections being read
    error_mm: float | None = None  # simulated sessions: MPJPE against the ground truth
    hip_aligned_mm: float | None = None

    @property
    def saving(self) -> float:
        """All views / views detected."""
        return self.all_views / max(self.detector_views, 1)

    def summary(self) -> str:
        """One line: people, time steps, cameras per step, detector calls saved."""
        rec = self.reconstruction
        T, C = len(self.cameras), self.all_views // max(len(self.cameras), 1)
        return (f"{len(rec.person_ids)} people over {T} time steps; {self.mean_cameras:.1f} of {C} cameras per step, "
                f"every body joint seen in two views in {np.mean(self.completed) * 100:.0f}% of the steps; "
                + (f"detected {self.detector_views / max(T, 1):.1f} of {C} views per step: {self.saving:.1f}x fewer "
                   "detector calls than every view" if self.detector_ran else
                   f"read {self.detector_views / max(T, 1):.1f} of {C} views' detections per step"))

    def report_section(self) -> str:
        """HTML for the report: what the agent looked at (cameras x time steps) and what that saved."""
        import html

        import plotly.graph_objects as go

        names = sorted({c for cams in self.cameras for c in cams} | set(self.reconstruction.rig.names
                                                                          if self.reconstruction.rig else []))
        used = np.array([[name in cams for cams in self.cameras] for name in names], float)
        order = np.full(used.shape, np.nan)
        for t, cams in enumerate(self.cameras):
            for i, c in enumerate(cams):
                order[names.index(c), t] = i + 1
        fig = go.Figure(go.Heatmap(z=used, x=[int(f) for f in self.reconstruction.frames], y=names,
                                   colorscale=[[0, "#f4f4f4"], [1, "#1f77b4"]], showscale=False,
                                   customdata=order, hovertemplate="%{y}, frame %{x}: visited %{customdata}<extra>"
                                                                   "</extra>"))
        fig.update_layout(height=140 + 22 * len(names), margin={"l": 60, "r": 20, "t": 10, "b": 40},
                          xaxis_title="frame (time step)")
        per_cam = "".join(f"<tr><td>{html.escape(n)}</td><td>{int(used[i].sum())}</td>"
                          f"<td>{used[i].mean() * 100:.0f}%</td></tr>" for i, n in enumerate(names))
        status = self.reconstruction.status
        shares = {s.name.lower(): (status == s).mean() * 100 for s in JointStatus if s != JointStatus.ESTIMATED}
        return (f"<h2>Views the agent chose</h2><p>{html.escape(self.summary())}. Joints: "
                + ", ".join(f"{v:.1f}% {k}" for k, v in shares.items())
                + " (interpolated: carried over from an earlier time step or filled between two).</p>"
                f"<table><tr><th>camera</th><th>time steps used</th><th>share</th></tr>{per_cam}</table>"
                + fig.to_html(full_html=False, include_plotlyjs=False))

    def views_doc(self) -> dict[str, Any]:
        """``active/views.json``."""
        return {"frames": [int(f) for f in self.reconstruction.frames], "cameras": self.cameras,
                "completed": self.completed, "mean_cameras": round(self.mean_cameras, 3),
                "detector_views": self.detector_views, "all_views": self.all_views, "detector_ran": self.detector_ran,
                "saving": round(self.saving, 2), "seconds": {k: round(v, 2) for k, v in self.seconds.items()},
                "provenance": self.reconstruction.provenance}


Progress = Callable[[int, int], None]
"""(time steps done, time steps) after each time step"""


def _run(ep: Any, net: Any, budget: int, fps: float, provenance: dict[str, Any], rig: Rig,
         detect_s: Callable[[], float] | None = None, progress: Progress | None = None,
         cameras: int | None = None) -> ActiveRun:
    from .env import run_sequence
    from .live import full_reconstruction
    from .policy import PolicySelector

    det0 = detect_s() if detect_s is not None else 0.0  # the first time step's views, detected to find the people
    t0 = time.perf_counter()
    res = run_sequence(ep, PolicySelector(net), budget=min(budget, ep.n_cameras),
                       fixed_cameras=None if cameras is None else min(cameras, ep.n_cameras),
                       on_view=None if progress is None else lambda v: progress(v.t + 1, ep.n_steps))
    rec = full_reconstruction(ep, res, fps, provenance)
    total = time.perf_counter() - t0
    det = detect_s() if detect_s is not None else 0.0
    return ActiveRun(rec, [[rig.names[c] for c in cams] for cams in res.cameras], res.completed.tolist(),
                     float(res.mean_cameras), ep.calls, int(ep.revealed.size),
                     {"detector": det, "agent": total - (det - det0)}, detect_s is not None)


def run_on_detections(detections: Detections2D, rig: Rig, net: Any, budget: int = 10, fps: float = 25.0,
                      first_camera: int = 0, provenance: dict[str, Any] | None = None,
                      progress: Progress | None = None, cameras: int | None = None) -> ActiveRun:
    """The agent over recorded detections (distorted px) of a calibrated rig; every frame is a time step.

    ``cameras``: exactly this many views per time step (default: auto mode, stop once every joint of everyone is
    in two views, or after ``budget``).
    """
    from .live import recorded_episode

    if list(detections.camera_names) != list(rig.names):
        rig = rig.subset(list(detections.camera_names))
    if len(detections.frames) == 0:
        raise ValueError("no frames to run on")
    ep = recorded_episode(detections, rig, first_camera)
    ep.revealed[:] = False  # count the views the agent reads
    ep.revealed[:, 0] = True
    return _run(ep, net, budget, fps, {"budget": budget, "cameras": cameras, **(provenance or {})}, rig,
                progress=progress, cameras=cameras)


class _LazyDetector:
    """BlazePose on one view at a time, filling the session's detection arrays in place.

    One tracker per camera, restarted over gaps: a view is detected from its own image.
    """

    def __init__(self, sources: list[Any], frames: NDArray[np.int64], dets: Detections2D, options: Any,
                 stills: bool = False) -> None:
        from dataclasses import replace

        from ..detect.blazepose import BlazePoseModels, BlazePoseTracker
        from ..detect.run import STILL_PASSES

        models = BlazePoseModels()
        self.sources, self.frames, self.dets = sources, frames, dets
        # stills: each image on its own, the detector then two landmark passes (as polypose detect does)
        self.passes = STILL_PASSES if stills else 1
        opts = replace(options, detect_interval=STILL_PASSES) if stills else options
        self.trackers = [BlazePoseTracker(opts, models) for _ in sources]
        self.last = [-10] * len(sources)
        self.seconds = 0.0

    def __call__(self, c: int, t: int) -> None:
        from ..detect.run import _frame_arrays
        from ..match.appearance import describe_people
        from ..skeleton import BLAZEPOSE33

        t0 = time.perf_counter()
        idx = int(self.frames[t])
        _, rgb = next(iter(self.sources[c].frames([idx])))
        if self.last[c] != t - 1 or self.passes > 1:
            self.trackers[c].reset()
        self.last[c] = t
        for _ in range(self.passes):
            people = self.trackers[c].process(rgb)
        if people.people:
            people.appearance = describe_people(rgb, np.array([q.keypoints for q in people.people]),
                                                np.array([q.visibility for q in people.people]), BLAZEPOSE33)
        a = _frame_arrays([idx], [people], False)
        P = min(a["keypoints"].shape[1], self.dets.keypoints.shape[2])
        self.dets.keypoints[c, t, :P] = a["keypoints"][0, :P]
        self.dets.confidence[c, t, :P] = np.where(np.isfinite(a["keypoints"][0, :P]).all(-1),
                                                  a["visibility"][0, :P], 0.0)
        if self.dets.appearance is not None:
            self.dets.appearance[c, t, :P] = a["appearance"][0, :P]
        self.seconds += time.perf_counter() - t0


def run_on_session(session: Any, rig: Rig, net: Any, budget: int = 10, frames: Any = None, first_camera: int = 0,
                   detect_options: Any = None, progress: Progress | None = None, cameras: int | None = None
                   ) -> ActiveRun:
    """The agent on a session's videos or image folders: the detector runs on the visited views only.

    ``frames``: a ``FrameRange`` of time steps (default every frame); ``detect_options``: ``BlazePoseOptions``;
    ``cameras``: as in ``run_on_detections``.
    """
    from ..detect.blazepose import N_BODY, BlazePoseOptions
    from ..io.video import FrameRange
    from ..match.appearance import N_BINS, PARTS
    from ..skeleton import BLAZEPOSE33
    from .live import recorded_episode

    names = list(session.camera_names)
    if list(rig.names) != names:
        missing = [n for n in names if n not in rig.names]
        if missing:
            from ..errors import CalibrationError

            raise CalibrationError(f"the calibration has no camera {missing[0]!r}", session.calibration,
                                   f"name the cameras as the videos are named ({', '.join(names)})")
        rig = rig.subset(names)
    n = min(s.n_frames for s in session.sources)
    idx = np.asarray((frames or FrameRange()).indices(n), np.int64)
    if len(idx) == 0:
        from ..errors import MissingInputError

        raise MissingInputError(f"no frames in the range asked (the videos have {n} frames)", session.root,
                                f"choose --frames inside 0:{n}")
    stills = bool(getattr(session, "stills", False))
    if detect_options is None:
        from ..reconstruct import STILLS_DETECTOR

        detect_options = STILLS_DETECTOR if stills else BlazePoseOptions()  # (the pipeline's choice for stills)
    opts = detect_options
    C, T, P = len(names), len(idx), opts.max_people
    dets = Detections2D(BLAZEPOSE33, tuple(names), idx, np.full((C, T, P, N_BODY, 2), np.nan),
                        np.zeros((C, T, P, N_BODY)), np.full((C, T, P), -1, np.int64),
                        np.full((C, T, P, len(PARTS), N_BINS), np.nan))
    detector = _LazyDetector(list(session.sources), idx, dets, opts, stills)
    fps = float(getattr(session.sources[0], "fps", 25.0) or 25.0) / (frames.step if frames else 1)
    ep = recorded_episode(dets, rig, first_camera, reveal=detector, revealed=np.zeros((C, T), bool))
    return _run(ep, net, budget, fps, {"session": str(session.root), "budget": budget, "cameras": cameras,
                                       "frames": [int(i) for i in idx[[0, -1]]]}, rig, lambda: detector.seconds,
                progress, cameras)


def run_on_sim_session(session: Path, net: Any, budget: int = 10, seed: int = 0) -> ActiveRun:
    """The agent on a session written by ``polypose sim``, scored on its ground truth.

    ``budget``: the most cameras per time step; ``seed``: the initial camera and the simulated appearance.
    """
    from ..reconstruction import JointStatus
    from ..sim.session import read_sim_session
    from ..skeleton import convert_joints
    from .env import errors_mm, run_sequence
    from .episode import SKELETON, Truth, episode_from_detections
    from .policy import PolicySelector

    dets, rig, truth, meta = read_sim_session(session)
    person = np.load(session / "ground_truth" / "truth.npz")["person"]
    D = dets.keypoints.shape[2]
    person = np.pad(person, ((0, 0), (0, 0), (0, max(D - person.shape[2], 0))), constant_values=-1)[:, :, :D]
    ep = episode_from_detections(np.random.default_rng(seed), dets, rig, person, len(truth.person_ids))
    res = run_sequence(ep, PolicySelector(net), budget=budget)
    T, M, J = res.estimates.shape[:3]
    written = np.where((res.status == JointStatus.MISSING)[..., None], np.nan, res.estimates)
    recon = Reconstruction(SKELETON, dets.frames, float(meta["fps"]), np.arange(M), written,  # type: ignore[arg-type]
                           res.confidence, res.status, np.full((T, M, J), np.nan), res.n_views, rig,
                           {"session": str(session), "budget": budget})
    gt = convert_joints(truth.points_3d, truth.skeleton, SKELETON)[0]
    err, hip = errors_mm(res.estimates, Truth(gt))
    visited = sum(len(c) for c in res.cameras)
    return ActiveRun(recon, [[rig.names[c] for c in cams] for cams in res.cameras], res.completed.tolist(),
                     float(res.mean_cameras), visited, T * len(rig), {}, False, float(err), float(hip))
