"""Detection benchmark: speed per camera, where the time goes, parallel cameras, and the official MediaPipe peer.

    python bench/bench_detect.py --out bench/RESULTS_detect.md [--peer-python .venv-mediapipe/bin/python]

Tables (printed, and written as Markdown):
1. frames/s per camera for 1 person (Pose2Sim Demo_SinglePerson) and 2 people (Demo_MultiPerson), detector every
   frame and every 5th frame, with the share of time in video decode / person detector / landmark model;
2. all 4 cameras of Demo_MultiPerson in 1 process vs one process per camera (2 workers on 2 cores);
3. detection rates and cross-view reprojection error with the real calibration;
4. the official MediaPipe Pose (single person, legacy graph) on the same videos in the same run: ms/frame and how
   far polypose's landmarks are from it (median px), with the detector on every frame (static) and tracking.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from polypose.datasets.pose2sim_demo import demo_dir
from polypose.detect import BlazePoseOptions, detect_camera, detect_session
from polypose.detect.blazepose import BlazePoseModels, detect_image
from polypose.io.calibration import read_calibration
from polypose.io.video import FrameRange, open_session, open_source
from polypose.testing import match_people_exhaustive

CAMERAS = ("cam01", "cam02", "cam03", "cam04")


def speed_table(models: BlazePoseModels) -> list[str]:
    rows = ["| people | detector every | camera | frames/s | ms/frame | decode | detector | landmarks | other |",
            "|---|---|---|---|---|---|---|---|---|"]
    for people, demo in ((1, "Demo_SinglePerson"), (2, "Demo_MultiPerson")):
        for interval in (1, 5):
            for cam in CAMERAS:
                src = open_source(demo_dir(demo) / "videos" / f"{cam}.mp4")
                t0 = time.perf_counter()
                res = detect_camera(src, options=BlazePoseOptions(detect_interval=interval))
                wall = time.perf_counter() - t0
                n = len(res.frames)
                shares = {k: v / wall for k, v in res.timings_s.items()}
                other = 1 - sum(shares.values())
                rows.append(f"| {people} | {interval} | {cam} | {n / wall:.1f} | {wall / n * 1e3:.1f} | "
                            f"{shares['decode']:.0%} | {shares['detector']:.0%} | {shares['landmarks']:.0%} | "
                            f"{other:.0%} |")
                print(rows[-1], flush=True)
    return rows


def parallel_table() -> list[str]:
    session = open_session([demo_dir("Demo_MultiPerson")])
    rows = ["| layout | wall s (4 cameras x 100 frames) | frames/s, all cameras | frames/s per camera |",
            "|---|---|---|---|"]
    for workers in (1, 2):
        t0 = time.perf_counter()
        detect_session(session, options=BlazePoseOptions(detect_interval=5), workers=workers, use_cache=False)
        wall = time.perf_counter() - t0
        layout = "1 process" if workers == 1 else f"{workers} processes (spawned, models loaded in each)"
        rows.append(f"| {layout} | {wall:.1f} | {400 / wall:.1f} | {400 / wall / workers:.1f} |")
        print(rows[-1], flush=True)
    return rows


def quality_table() -> list[str]:
    rows = ["| demo | detector every | frames with everyone, per camera | matched people per frame | "
            "median reprojection px (p90) |", "|---|---|---|---|---|"]
    for people, demo in ((1, "Demo_SinglePerson"), (2, "Demo_MultiPerson")):
        session = open_session([demo_dir(demo)])
        rig = read_calibration(session.calibration)
        for interval in (1, 5):
            res = detect_session(session, options=BlazePoseOptions(detect_interval=interval), workers=2,
                                 use_cache=False)
            rates = " / ".join(f"{c.name} {(c.n_people >= people).mean():.0%}" for c in res.cameras)
            dets = res.to_detections2d()
            errs, matched = [], []
            for t in range(len(dets.frames)):
                found = match_people_exhaustive(rig, dets.keypoints[:, t], dets.confidence[:, t])
                matched.append(len(found))
                errs += [m.reproj_error_px[np.isfinite(m.reproj_error_px)] for m in found]
            e = np.concatenate(errs)
            hist = np.bincount(matched, minlength=people + 1)
            rows.append(f"| {demo} | {interval} | {rates} | {' / '.join(map(str, hist))} (0 / 1 / ...) | "
                        f"{np.median(e):.1f} ({np.percentile(e, 90):.1f}) |")
            print(rows[-1], flush=True)
    return rows


def peer_table(peer_python: Path, models: BlazePoseModels) -> list[str]:
    videos = [demo_dir("Demo_SinglePerson") / "videos" / f"{c}.mp4" for c in CAMERAS]
    rows = ["| mode | camera | MediaPipe ms/frame | polypose ms/frame (same mode) | polypose − MediaPipe median px "
            "(p90) |", "|---|---|---|---|---|"]
    for static in (True, False):
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [str(peer_python), str(Path(__file__).with_name("peer_mediapipe.py")), tmp, *map(str, videos)]
            subprocess.run(cmd + (["--static"] if static else []), check=True, capture_output=True)
            peers = {v.stem: dict(np.load(Path(tmp) / f"{v.stem}.npz")) for v in videos}
        for v in videos:
            peer = peers[v.stem]
            ref = peer["keypoints"] - 0.5  # MediaPipe's continuous coordinates → pixel centres at integers
            ours, secs = _single_person(v, static, models)
            d = np.linalg.norm(ours - ref, axis=-1)
            rows.append(f"| {'detector every frame' if static else 'tracking'} | {v.stem} | "
                        f"{np.mean(peer['seconds']) * 1e3:.1f} | {secs * 1e3:.1f} | {np.nanmedian(d):.2f} "
                        f"({np.nanpercentile(d, 90):.2f}) |")
            print(rows[-1], flush=True)
    return rows


def _single_person(video: Path, static: bool, models: BlazePoseModels) -> tuple[np.ndarray, float]:
    """polypose configured like the official graph: one person, whole frame only, no duplicate tiles."""
    opts = BlazePoseOptions(max_people=1, tiles=0, detect_interval=1 if static else 10**6)
    src = open_source(video)
    out = np.full((src.n_frames, 33, 2), np.nan)
    if static:
        frames = list(src.frames(range(src.n_frames)))  # decoded first: timed like the peer, process only
        t0 = time.perf_counter()
        for i, rgb in frames:
            found = detect_image(rgb, opts, passes=1, models=models)
            if found.people:
                out[i] = found.people[0].keypoints
        return out, (time.perf_counter() - t0) / len(frames)
    res = detect_camera(src, FrameRange(), opts)
    ok = res.track_id[:, 0] >= 0
    out[res.frames[ok]] = res.keypoints[ok, 0]
    return out, (res.timings_s["detector"] + res.timings_s["landmarks"]) / len(res.frames)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--peer-python", type=Path, default=Path(".venv-mediapipe/bin/python"))
    args = ap.parse_args()
    models = BlazePoseModels()
    head = [f"# Detection benchmark\n\n`python bench/bench_detect.py` — {platform.machine()}, "
            f"{platform.processor() or 'cpu'}, LiteRT 1 thread per model; Pose2Sim demo videos 1088x1920, 100 "
            "frames per camera; detector tiles on (1 level), up to 4 people.\n"]
    sections = [("## Speed per camera (1 process)", speed_table(models)),
                ("## Cameras in parallel (Demo_MultiPerson, detector every 5th frame)", parallel_table()),
                ("## Detection rates and cross-view consistency (real Qualisys calibration)", quality_table())]
    if args.peer_python.is_file():
        sections.append(("## The official MediaPipe Pose, same videos, same run (Demo_SinglePerson)",
                         peer_table(args.peer_python, models)))
    else:
        print(f"peer skipped: no {args.peer_python} (make bench builds it)")
    text = "\n".join(head + [f"{title}\n\n" + "\n".join(rows) + "\n" for title, rows in sections])
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
