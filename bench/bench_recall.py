"""Recall benchmark: in how many frames each person is detected per camera, before and after cross-view recovery.

    python bench/bench_recall.py [--out bench/RESULTS_detect.md]

A person counts as detected in a camera's frame when a detection lies on their projection (median joint distance
under 15% of the projected body's size, one detection per person; ``polypose.detect.recover.person_recall``).
The figures are written into ``--out`` between the ``<!-- recall -->`` markers (the rest of the file is
bench_detect.py's and stays as it is). Tables:

1. Pose2Sim Demo_SinglePerson and Demo_MultiPerson (4 calibrated 1088x1920 videos): per camera and person,
   frames in view, detected before / after recovery, and the reprojection error of the recovered detections;
2. the wall time of ``polypose reconstruct SESSION --workers 2`` (the command, report included, fresh detection
   cache) with ``--no-recover`` and with recovery, in the same run, alternated, median of ``--repeats``;
3. the Panoptic pizza1 still (5 HD views letterboxed to 960x512, one frame) as a stills session: per view and
   person, detected before / after, and every miss with how much of the person the simulator's occlusion test
   (capsules around the reconstructed bones) leaves visible.

A simulated dome session has no images, so the landmark model has nothing to look at there: recovery does not
apply to it and it has no row here.
"""

from __future__ import annotations

import argparse
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from polypose.datasets import find_data_dir
from polypose.datasets.panoptic import pizza1_still_session
from polypose.datasets.pose2sim_demo import demo_dir
from polypose.detect import BlazePoseOptions, detect_session
from polypose.detect.recover import RECOVERED_TRACK_BASE, Recovery, person_recall
from polypose.io.calibration import read_calibration
from polypose.io.reconstruction import read_reconstruction
from polypose.io.video import Session, open_session
from polypose.reconstruct import (
    reconstruct_detections,
    reconstruct_stills,
    recover_and_associate,
)
from polypose.reconstruction import JointStatus, Reconstruction
from polypose.sim.occlusion import Visibility, joint_visibility

MARK_START, MARK_END = "<!-- recall -->", "<!-- /recall -->"


def fresh_copy(demo: Path, root: Path) -> Path:
    """A session at ``root`` with the demo's videos (links) and calibration, and no detection cache."""
    (root / "videos").mkdir(parents=True)
    for video in sorted((demo / "videos").glob("*.mp4")):
        (root / "videos" / video.name).symlink_to(video)
    shutil.copy(demo / "calibration.toml", root / "calibration.toml")
    return root


def recovered_error_px(rec: Recovery, recon: Reconstruction) -> float:
    """Median distance (px) of the recovered landmarks (visibility ≥ 0.5) to the final reconstruction's projection.

    The person is the one the landmarks were recovered for (their track id), looked up by id in the final
    reconstruction: right while association keeps the ids (the demos: 0 and 1 before and after).
    """
    assert recon.rig is not None
    index = {int(f): t for t, f in enumerate(recon.frames.tolist())}
    pid = {int(p): k for k, p in enumerate(recon.person_ids.tolist())}
    errors = []
    for cam in rec.detections.cameras:
        if cam.recovered is None:  # nothing recovered in any round
            continue
        for i, slot in zip(*np.nonzero(cam.recovered), strict=True):
            t, k = index[int(cam.frames[i])], pid.get(int(cam.track_id[i, slot]) - RECOVERED_TRACK_BASE)
            if k is None:
                continue
            uv = recon.rig[cam.name].project(recon.points_3d[t, k])
            use = (cam.visibility[i, slot] >= 0.5) & np.isfinite(uv).all(-1)
            d = np.linalg.norm(cam.keypoints[i, slot][use] - uv[use], axis=1)
            errors.append(d)
    return float(np.median(np.concatenate(errors))) if errors else float("nan")


def missed(rec: Recovery, recon: Reconstruction) -> int:
    """Person-views in view with no detection on them (over cameras, people and frames)."""
    return sum(n - seen for people in person_recall(rec.detections, recon).values() for seen, n in people.values())


def _num(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.1f}"


def recall_rows(name: str, before: Recovery, recon: Reconstruction, rec: Recovery) -> list[str]:
    b, a = person_recall(before.detections, recon), person_recall(rec.detections, recon)
    rows = []
    for cam in a:
        for pid, (seen, n) in a[cam].items():
            was = b[cam][pid][0]
            rows.append(f"| {name} | {cam} | #{pid} | {n} | {was} ({was / max(n, 1):.0%}) | "
                        f"{seen} ({seen / max(n, 1):.0%}) |")
    return rows


def demos_tables(repeats: int) -> tuple[list[str], list[str]]:
    recall = ["| input | camera | person | frames in view | detected before | after recovery |",
              "|---|---|---|---|---|---|"]
    timing = ["| input | `polypose reconstruct --no-recover`, s | with recovery, s | recovery's share (every run, s) | "
              "person-views missed before / after | recovered landmarks vs reconstruction, median px | "
              "reconstruction median reprojection px without / with |", "|---|---|---|---|---|---|---|"]
    for demo in ("Demo_SinglePerson", "Demo_MultiPerson"):
        src = demo_dir(demo)
        with tempfile.TemporaryDirectory() as tmp:
            times: dict[str, list[float]] = {"plain": [], "recover": []}
            recons = {}
            for r in range(repeats):  # alternated, so that the machine's drift hits both alike
                for label, flag in (("plain", "--no-recover"), ("recover", "--recover")):
                    root = fresh_copy(src, Path(tmp) / f"{label}{r}")
                    t0 = time.perf_counter()  # the command a user runs, report included, fresh detection cache
                    subprocess.run([str(Path(sys.executable).parent / "polypose"), "reconstruct", str(root),
                                    "--workers", "2", flag], check=True, capture_output=True)
                    times[label].append(time.perf_counter() - t0)
                    recons[label] = read_reconstruction(root / "reconstruction" / "reconstruction.json")
            walls = {k: float(np.median(v)) for k, v in times.items()}
            session = open_session([Path(tmp) / "plain0"])
            dets = detect_session(session)  # cached by the run above
            rig = read_calibration(session.calibration)
            fps = session.sources[0].fps
            first = reconstruct_detections(dets, rig, fps)
            rec, final = recover_and_associate(session, dets, first,
                                                  lambda d: reconstruct_detections(d, rig, fps))  # noqa: B023
        recall += recall_rows(demo, Recovery(dets), final, rec)
        med = {k: np.nanmedian(r.reproj_error_px[r.status == JointStatus.TRIANGULATED]) for k, r in recons.items()}
        extra = walls["recover"] / walls["plain"] - 1
        spread = "; ".join(f"{k} " + " / ".join(f"{v:.1f}" for v in t) for k, t in times.items())
        timing.append(f"| {demo} | {walls['plain']:.1f} | {walls['recover']:.1f} | {extra:+.0%} ({spread}) | "
                      f"{missed(Recovery(dets), final)} / {missed(rec, final)} | "
                      f"{_num(recovered_error_px(rec, final))} | "
                      f"{med['plain']:.2f} / {med['recover']:.2f} |")
        print(*recall[-8:], timing[-1], sep="\n", flush=True)
    return recall, timing


def pizza_session(root: Path) -> Session:
    """The pizza1 still as a user's image session (images/<camera>/<frame>.jpg and a calibration for them)."""
    return open_session([pizza1_still_session(find_data_dir() / "panoptic", root)])


def pizza_table() -> list[str]:
    rows = ["| detector | view | person | detected before | after recovery | joints visible / hidden by others "
            "(occlusion test) |", "|---|---|---|---|---|---|"]
    misses = []
    with tempfile.TemporaryDirectory() as tmp:
        session = pizza_session(Path(tmp) / "pizza")
        rig = read_calibration(session.calibration)
        for detector in (BlazePoseOptions(), BlazePoseOptions(tiles=2, max_people=10)):
            dets = detect_session(session, options=detector, stills=True)
            first = reconstruct_stills(dets, rig)
            rec, final = recover_and_associate(session, dets, first,
                                                  lambda d: reconstruct_stills(d, rig),
                                                  detect_options=detector)
            b, a = person_recall(dets, final), person_recall(rec.detections, final)
            vis, _ = joint_visibility(final.rig, final.points_3d[0], final.skeleton)  # (C, P, J)
            label = f"tiles {detector.tiles}, up to {detector.max_people}"
            for c, cam in enumerate(a):
                for k, (pid, (seen, n)) in enumerate(a[cam].items()):
                    inside = vis[c, k] != Visibility.OUTSIDE
                    shown = (vis[c, k] == Visibility.VISIBLE).sum() / max(int(inside.sum()), 1)
                    hidden = (vis[c, k] == Visibility.OCCLUDED).sum() / max(int(inside.sum()), 1)
                    if n == 0:
                        rows.append(f"| {label} | {cam} | #{pid} | out of view | | |")
                        continue
                    rows.append(f"| {label} | {cam} | #{pid} | {'yes' if b[cam][pid][0] else 'no'} | "
                                f"{'yes' if seen else 'no'} | {shown:.0%} / {hidden:.0%} |")
                    if not seen:
                        misses.append(f"{label}: {cam} #{pid} ({shown:.0%} of its joints visible, {hidden:.0%} "
                                      "hidden by others)")
            rows.append(f"| {label} | all | {len(final.person_ids)} people | | | |")
            print(*rows[-6:], sep="\n", flush=True)
    rows.append("")
    rows.append("Misses after recovery: " + ("; ".join(misses) if misses else "none") + ".")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "RESULTS_detect.md")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each command (medians reported)")
    args = ap.parse_args()
    recall, timing = demos_tables(args.repeats)
    pizza = pizza_table()
    section = [MARK_START, "## Recall: frames where each person is detected, per camera (cross-view recovery)", "",
               f"`python bench/bench_recall.py` — {platform.machine()}, {platform.processor() or 'cpu'}; "
               "a person counts as detected where a detection lies on their projection (median joint distance "
               "< 15% of the body's projected size, one detection per person).", "",
               "### Pose2Sim demos, `polypose reconstruct` (default detector)", "", *recall, "",
               "### Cost: `polypose reconstruct SESSION --workers 2`, fresh detection cache, "
               f"median of {args.repeats} alternated runs", "", *timing,
               "",
               "### Panoptic pizza1 still, 5 views, as a stills session", "", *pizza, "", MARK_END]
    text = args.out.read_text() if args.out.is_file() else ""
    if MARK_START in text:
        text = text[:text.index(MARK_START)] + "\n".join(section) + text[text.index(MARK_END) + len(MARK_END):]
    else:
        text = text.rstrip() + "\n\n" + "\n".join(section) + "\n"
    args.out.write_text(text)
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
