"""Editing-engine benchmark: time per operation, and the scripted user on the Pose2Sim single-person demo.

    python bench/bench_edit.py --out bench/RESULTS_edit.md

1. Speed on the demo's cam01 body track (1080x1920, the BlazePose initialisation): a drag update per joint class
   (the live preview: target ≤ 5 ms), a snap to the person mask (≤ 200 ms), a propagation over 10 frames
   (≤ 500 ms; Lucas–Kanade included, and the Eq. 3 solve alone with given tracks).
2. The scripted users (``polypose eval edit``), cam01 edited, the 4-camera calibrated reconstruction as reference:
   every user (2d, 2d+order, 2d+side over S = 2, 5, 10 cm) and view set, then the variants that isolate what each
   part contributes (propagation, the paper's propagation, the Eq. 3 refinement, the torso, the camera model, the
   measured shape).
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
from polypose.edit.pose import HANDLES, JOINT_CLASS, JointClass, flip_joint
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
    flips = [(int(t), j) for t in rng.integers(0, track.n_frames, 20) for j in HANDLES]
    it_f = iter(flips)
    ms = _median_ms(lambda: flip_joint(track.model, session.pose(flips[0][0]), session.track.view(0),
                                       next(it_f)[1]), len(flips))
    rows.append(f"| flip (the other side of the ring or sphere) | {ms:.2f} | {len(flips)} | ≤ 5 |")
    deps = [(int(t), j, session.depth(int(t), j) + rng.normal(0, 0.1)) for t in rng.integers(0, track.n_frames, 20)
            for j in HANDLES]
    it_d = iter(deps)
    ms = _median_ms(lambda: session.preview_depth(*next(it_d), chain=True), len(deps))
    rows.append(f"| side-view depth drag preview (limb follows) | {ms:.2f} | {len(deps)} | ≤ 5 |")
    it_c = iter(calls)
    ms = _median_ms(lambda: session.preview_drag(*next(it_c), chain=True), len(calls))
    rows.append(f"| drag preview, limb follows ({cls.value} of the last row) | {ms:.2f} | {len(calls)} | ≤ 5 |")
    starts = [0, 20, 40, 60, 80]
    it3 = iter(starts)
    ms = _median_ms(lambda: propagate(session.track, next(it3), 10,
                                      LucasKanadeTracker(media.gray)), len(starts))
    rows.append(f"| propagation over 10 frames, Lucas–Kanade tracking included | {ms:.0f} | {len(starts)} | ≤ 500 |")
    fixed = FixedTracks(np.stack([handle_positions(track, t) for t in range(track.n_frames)]) + 3.0)
    it4 = iter(starts)
    ms = _median_ms(lambda: propagate(session.track, next(it4), 10, fixed), len(starts))
    rows.append(f"| propagation over 10 frames, Eq. 3 solve alone (given tracks) | {ms:.0f} | {len(starts)} | |")
    it5 = iter(starts)
    ms = _median_ms(lambda: session.propagate(next(it5), 9), len(starts))
    rows.append(f"| propagation over 9 frames as the editor runs it (correction carried, detections, refusal) | "
                f"{ms:.0f} | {len(starts)} | ≤ 500 |")
    session.log.close()
    return rows


U = ScriptedUserOptions
#: (label, pose2sim_scripted_user keywords, PropagateOptions keywords)
VARIANTS = (
    ("2d (image clicks only)", dict(options=U(user="2d")), {}),
    ("2d+order (default)", dict(options=U(user="2d+order")), {}),
    ("2d+side, S = 2 cm", dict(options=U(user="2d+side", depth_noise_cm=2.0)), {}),
    ("2d+side, S = 5 cm", dict(options=U(user="2d+side", depth_noise_cm=5.0)), {}),
    ("2d+side, S = 10 cm", dict(options=U(user="2d+side", depth_noise_cm=10.0)), {}),
    ("views cam01,cam03", dict(views=("cam01", "cam03")), {}),
    ("views cam01,cam02", dict(views=("cam01", "cam02")), {}),
    ("views cam01,cam02,cam03,cam04", dict(views=("cam01", "cam02", "cam03", "cam04")), {}),
    ("2d+order, keyframes only (no propagation)", dict(options=U(propagate=False)), {}),
    ("2d+order, the paper's propagation (smoothness of θ', Lucas–Kanade)", dict(tracker="lk"), {"carry": False}),
    ("2d+order, carried correction without the Eq. 3 refinement", dict(), {"iterations": 0}),
    ("2d+order, no torso placement", dict(options=U(torso=False)), {}),
    ("2d+order, weak perspective (iPose's camera)", dict(projection="weak"), {}),
    ("views cam01,cam03, no shape measured", dict(views=("cam01", "cam03"), options=U(shape=False)), {}),
)


def scripted(case: EditCase, work: Path) -> list[str]:
    rows = ["| user / variant | MPJPE before → after mm | keyframes | propagated frames (refused) | PA-MPJPE after | "
            "2D before → after px | keyframes / 100 frames | drags / 100 frames | flips | wall s |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for label, kw, prop in VARIANTS:
        t0 = time.perf_counter()
        r = pose2sim_scripted_user(work, case=case, propagate_options=PropagateOptions(**prop), **kw).as_json()
        rows.append(f"| {label} | {r['mpjpe_before_mm']} → **{r['mpjpe_after_mm']}** "
                    f"({100 * (r['mpjpe_after_mm'] / r['mpjpe_before_mm'] - 1):+.0f}%) | "
                    f"{r['mpjpe_keyframes_before_mm']} → {r['mpjpe_keyframes_after_mm']} | "
                    f"{r['mpjpe_propagated_frames_before_mm']} → {r['mpjpe_propagated_frames_after_mm']} "
                    f"({r['refused_frames']}) | {r['pa_mpjpe_after_mm']} | {r['error_2d_before_px']} → "
                    f"{r['error_2d_after_px']} | {r['edits_per_100_frames']} | {r['drags_per_100_frames']} | "
                    f"{r['flips']} | {time.perf_counter() - t0:.0f} |")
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
                 "`polypose eval edit --user U [--views ...] --json`. Keyframe every 10 frames (10 edits per 100 "
                 "frames). One view: the torso's four corners first (order users take the mirrored torso when "
                 "its near side is wrong), then up to 15 chain drags from the torso outwards to the reference's "
                 "projection + 2 px noise (order users flip a joint whose depth order against its parent differs "
                 "from the reference's by 5 cm or more; side users set each dragged joint's depth from the "
                 "reference's relative to the pelvis + N(0, S)). Users who can measure 3D (side, views) set the "
                 "body's shape from their measurements at the keyframes first. Views: the hips and shoulders "
                 "clicked in each view (torso placed on their triangulation), then every handle. Propagation: "
                 "each keyframe's correction carried to the next keyframe (faded), Eq. 3 refinement with the "
                 "depth kept, refusal of frames that end farther from their detections. MPJPE pelvis-aligned in "
                 "cam01's frame over hips, knees, ankles, shoulders, elbows, wrists, neck and head, over all 100 "
                 "frames; then over the 10 keyframes and the frames propagation changed (refused frames in "
                 "brackets); 2D: mean over the handles the reference has. The reference's metric depth is never "
                 "used by 2d and 2d+order.", "",
                 *scripted(case, work), "", "## Diagnostics", "", *diagnostics(case), ""]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
