"""Editing-engine benchmark: time per operation, and the scripted user on the Pose2Sim single-person demo.

    python bench/bench_edit.py --out bench/RESULTS_edit.md

1. Speed on the demo's cam01 body track (1080x1920, the BlazePose initialisation): a drag update per joint class
   (the live preview: target ≤ 5 ms), a snap to the person mask (≤ 200 ms), a propagation over 10 frames
   (≤ 500 ms; Lucas–Kanade included, and the Eq. 3 solve alone with given tracks).
2. The scripted user (``polypose eval edit``), cam01 edited, the 4-camera calibrated reconstruction as reference:
   the paper's configuration, then the variants that isolate what limits it (camera model, tracker, a pull of Δθ to
   0, snapping, propagation).
3. Diagnostics: how well a weak-perspective camera can match the reference's own projection, and how far the two
   trackers drift from the reference's 2D joints over 9 frames.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from polypose.body.fit import fit_weak_camera
from polypose.body.model import JOINTS
from polypose.edit.init import monocular_track
from polypose.edit.log import EditLog
from polypose.edit.pose import HANDLES, JOINT_CLASS, JointClass
from polypose.edit.propagate import (
    DetectionOffsetTracker,
    FixedTracks,
    LucasKanadeTracker,
    PropagateOptions,
    handle_positions,
    propagate,
)
from polypose.edit.scripted_user import EditCase, ScriptedUserOptions, load_pose2sim_case, pose2sim_scripted_user
from polypose.edit.session import EditSession, VideoMedia


def _median_ms(fn, n: int) -> float:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(out)


def speed(case: EditCase, work: Path) -> list[str]:
    track = monocular_track(case.detections, fps=case.fps)
    media = VideoMedia(case.source, case.detections)
    session = EditSession(EditLog(work / "speed.sqlite", track), media)
    rng = np.random.default_rng(0)
    rows = ["| operation | median ms | calls | target |", "|---|---|---|---|"]
    for cls in (JointClass.FIRST_LEVEL, JointClass.SECOND_LEVEL, JointClass.END_EFFECTOR):
        joints = [j for j in HANDLES if JOINT_CLASS[j] is cls]
        calls = [(int(t), j, session.handles_px(int(t))[HANDLES.index(j)] + rng.normal(0, 15, 2))
                 for t in rng.integers(0, track.n_frames, 40) for j in joints]
        it = iter(calls)
        ms = _median_ms(lambda it=it: session.preview_drag(*next(it)), len(calls))
        rows.append(f"| drag preview, {cls.value} ({', '.join(JOINTS[j] for j in joints)}) | {ms:.2f} | "
                    f"{len(calls)} | ≤ 5 |")
    snaps = [(int(t), j) for t in rng.integers(0, track.n_frames, 10) for j in HANDLES]
    it2 = iter(snaps)
    ms = _median_ms(lambda: session.snap(*next(it2)), len(snaps))
    rows.append(f"| snap (mask split, contours, RANSAC, two pose-mode updates; recorded when applied) | {ms:.1f} | "
                f"{len(snaps)} | ≤ 200 |")
    starts = [0, 20, 40, 60, 80]
    it3 = iter(starts)
    ms = _median_ms(lambda: propagate(session.track, next(it3), 10,
                                      LucasKanadeTracker(media.gray)), len(starts))
    rows.append(f"| propagation over 10 frames, Lucas–Kanade tracking included | {ms:.0f} | {len(starts)} | ≤ 500 |")
    fixed = FixedTracks(np.stack([handle_positions(track, t) for t in range(track.n_frames)]) + 3.0)
    it4 = iter(starts)
    ms = _median_ms(lambda: propagate(session.track, next(it4), 10, fixed), len(starts))
    rows.append(f"| propagation over 10 frames, Eq. 3 solve alone (given tracks) | {ms:.0f} | {len(starts)} | |")
    session.log.close()
    return rows


VARIANTS = (
    ("paper: weak perspective, Lucas–Kanade, snapping on", dict(), {}),
    ("  snapping off", dict(options=ScriptedUserOptions(snap=False)), {}),
    ("  no propagation (keyframes only)", dict(options=ScriptedUserOptions(propagate=False)), {}),
    ("  detection-offset tracker", dict(tracker="detections"), {}),
    ("pinhole camera (cam01's intrinsics), Lucas–Kanade", dict(projection="pinhole"), {}),
    ("  + λ_θ = 100 (pull of Δθ to 0)", dict(projection="pinhole"), {"lambda_theta": 100.0}),
    ("  + detection-offset tracker", dict(projection="pinhole", tracker="detections"), {}),
    ("  + detection-offset tracker + λ_θ = 100", dict(projection="pinhole", tracker="detections"),
     {"lambda_theta": 100.0}),
    ("every frame a keyframe (600 drags / 100 frames), no propagation, pinhole",
     dict(projection="pinhole", options=ScriptedUserOptions(keyframe_every=1, propagate=False)), {}),
)


def scripted(case: EditCase, work: Path) -> list[str]:
    rows = ["| variant | MPJPE before → after mm | PA-MPJPE before → after mm | 2D before → after px | "
            "keyframes / 100 frames | drags / 100 frames | snaps applied / declined | wall s |",
            "|---|---|---|---|---|---|---|---|"]
    for label, kw, prop in VARIANTS:
        t0 = time.perf_counter()
        r = pose2sim_scripted_user(work, case=case, propagate_options=PropagateOptions(**prop), **kw).as_json()
        rows.append(f"| {label} | {r['mpjpe_before_mm']} → {r['mpjpe_after_mm']} | {r['pa_mpjpe_before_mm']} → "
                    f"{r['pa_mpjpe_after_mm']} | {r['error_2d_before_px']} → {r['error_2d_after_px']} | "
                    f"{r['edits_per_100_frames']} | {r['drags_per_100_frames']} | {r['snaps_applied']} / "
                    f"{r['snaps_declined']} | {time.perf_counter() - t0:.0f} |")
        print(rows[-1], flush=True)
    return rows


def _axis_errors(case: EditCase) -> list[str]:
    """Where the initialisation's error lies: per camera axis, pelvis-aligned."""
    from polypose.edit.scripted_user import EVAL_POINTS

    P = monocular_track(case.detections, fps=case.fps).positions()
    d = (P - P[:, :1])[:, list(EVAL_POINTS)] - (case.reference_cam - case.reference_cam[:, :1])[:, list(EVAL_POINTS)]
    ax = np.nanmean(np.abs(d), axis=(0, 1)) * 1e3
    return [f"- The initialisation's error per cam01 axis (mean absolute, pelvis-aligned): x {ax[0]:.0f} mm, "
            f"y {ax[1]:.0f} mm, z (depth) {ax[2]:.0f} mm; MPJPE "
            f"{np.nanmean(np.linalg.norm(d, axis=-1)) * 1e3:.1f} mm."]


def diagnostics(case: EditCase) -> list[str]:
    ref = case.reference_px
    X = case.reference_cam - case.reference_cam[:, :1]
    ok = np.isfinite(ref).all(-1)
    w = case.detections.image_size[0]
    wk = fit_weak_camera(X, ref, ok.astype(float), w)
    e = np.linalg.norm(((X[..., :2] + wk[:, None, :2]) * wk[:, None, 2:] + 1) * (w / 2) - ref, axis=-1)
    rows = [f"- The best weak-perspective camera per frame for the reference's *own* 3D joints misses their "
            f"perspective projection by {np.nanmedian(e):.1f} px median, {np.nanpercentile(e, 90):.1f} px p90 "
            f"(person at {np.nanmedian(case.reference_cam[:, 0, 2]):.2f} m, body depth range "
            f"{np.nanmedian(np.nanmax(X[..., 2], 1) - np.nanmin(X[..., 2], 1)):.2f} m): exact 2D edits under "
            "weak perspective must distort the body by about that much.", "", *_axis_errors(case), "",
            "| tracker | mean px error against the reference's 2D joints after 1 / 3 / 5 / 9 frames | kept after 9 |",
            "|---|---|---|"]
    import cv2

    frames = {i: cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) for i, rgb in case.source.frames(range(len(ref)))}
    h_ref = ref[:, list(HANDLES)]
    dets = case.handle_detections_px()
    for name, make in (("Lucas–Kanade, 21 px window, FB 1.5 px", lambda: LucasKanadeTracker(frames.__getitem__)),
                       ("detection offset", lambda: DetectionOffsetTracker(dets))):
        errs, kept = [], []
        for start in range(0, len(ref) - 10, 10):
            p, v = make().track(start, h_ref[start], 9)
            err = np.where(v, np.linalg.norm(p - h_ref[start + 1:start + 10], axis=-1), np.nan)
            errs.append(np.nanmean(err, axis=1))
            kept.append(v[-1][np.isfinite(h_ref[start]).all(-1)].mean())
        m = np.nanmean(errs, axis=0)
        rows.append(f"| {name} | {m[0]:.1f} / {m[2]:.1f} / {m[4]:.1f} / {m[8]:.1f} | {np.mean(kept):.0%} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("bench/RESULTS_edit.md"))
    args = ap.parse_args()
    case = load_pose2sim_case("cam01")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        lines = ["# Editing-engine benchmark", "",
                 f"`python bench/bench_edit.py` — {platform.machine()}, {platform.python_version()}; Pose2Sim "
                 "Demo_SinglePerson cam01 (1080x1920, 100 frames at 60 fps), BlazePose initialisation.", "",
                 "## Time per operation", "", *speed(case, work), "",
                 "## Scripted user (cam01 edited; reference: the 4-camera calibrated reconstruction)", "",
                 "Keyframe every 10 frames, up to 6 drags each (largest 2D error first, until all < 10 px), "
                 "camera-mode box alignment first on weak-perspective tracks, propagation to the next keyframe. "
                 "MPJPE pelvis-aligned in cam01's frame over hips, knees, ankles, shoulders, elbows, wrists, neck "
                 "and head; 2D: mean over the handles the reference has.", "",
                 *scripted(case, work), "", "## Diagnostics", "", *diagnostics(case), ""]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
