"""Calibration from the people on every window of Shelf 300-600 (issue 26's checks).

    make bench-calibrate-windows
    (= .venv/bin/python bench/bench_calibrate_windows.py --out bench/RESULTS_calibrate.md: replaces the file's
       section that starts at MARKER, bench/sections.py)

1. **150-frame windows** (300-449, 375-524, 450-599): ``polypose eval shelf --frames a:b --calibration auto``
   (:func:`polypose.datasets.shelf.evaluate_shelf`): the cameras against Shelf's file, and the reconstruction
   against the same pipeline with the file's rig (``agreement``: joints after one similarity, identities, people
   per frame); PCP where the ground truth covers the window, beside the true rig's.
2. **50-frame windows** (300-349 ... 550-599): the status, the cameras' errors and their σ: each window must be
   within 2° / 10 cm of the file's rig, or flagged (status other than OK).
The crowd (8 people in the simulated dome) is bench/bench_calibrate_crowd.py's section.

Needs ../shared/data (Shelf). Run alone: the timings are wall clock on a quiet machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from polypose.calibrate.from_people import SelfCalibrationOptions, calibrate_from_people
from polypose.datasets import find_data_dir
from polypose.datasets.shelf import (
    IMAGE_SIZE,
    candidates_to_detections,
    evaluate_shelf,
    read_shelf_calibration,
    read_shelf_candidates,
)
from polypose.metrics import camera_pose_errors
from sections import publish

MARKER = "<!-- bench_calibrate_windows.py -->"
ROTATION_DEG, CENTRE_M = 2.0, 0.10  # the bounds for a 50-frame window said OK


def _cells(rot: np.ndarray, centre: np.ndarray) -> str:
    return " / ".join(f"{r:.2f}" for r in rot) + " | " + " / ".join(f"{c * 100:.1f}" for c in centre)


def long_windows(root: Path) -> list[str]:
    rows = []
    for a, b in ((300, 450), (375, 525), (450, 600)):
        t0 = time.perf_counter()
        doc = evaluate_shelf(root, calibration="auto", frames=(a, b))
        seconds = time.perf_counter() - t0
        true_pcp = evaluate_shelf(root, frames=(a, b))["pcp"]["average"] if doc["pcp"] is not None else None
        cams = doc["cameras"]
        rot = np.array([c["rotation_error_deg"] for c in cams.values()])
        centre = np.array([c["center_error_m"] for c in cams.values()])
        agree = doc["agreement"]
        pcp = (f"{doc['pcp']['average']:.2f} vs {true_pcp:.2f}" if true_pcp is not None else "no ground truth")
        sigma = np.array([[c["sigma_rotation_deg"], c["sigma_center_m"]] for c in cams.values()])
        rows.append(f"| {a}-{b - 1} | {doc['calibration_status']} | {_cells(rot, centre)} | "
                    f"{sigma[:, 0].max():.2f} / {sigma[:, 1].max() * 100:.1f} | "
                    f"{agree['median_joint_mm']:.1f} | {agree['identity_agreement']:.3f} | "
                    f"{agree['identity_switches']} | {agree['people_per_frame_auto']:.2f} vs "
                    f"{agree['people_per_frame_true']:.2f} | {pcp} | {seconds:.0f} |")
        print(rows[-1], flush=True)
    return rows


def short_windows(root: Path) -> list[str]:
    shelf = root / "shelf"
    ref = read_shelf_calibration(shelf / "calibration_metres.json")
    cands = [read_shelf_candidates(shelf / "detections" / f"{c}.txt", IMAGE_SIZE, first_frame=300) for c in range(5)]
    dets = candidates_to_detections(cands, ref.names)
    rows = []
    for a in range(300, 600, 50):
        d = dets.select_frames((dets.frames >= a) & (dets.frames < a + 50))
        t0 = time.perf_counter()
        cal = calibrate_from_people(d, ref, SelfCalibrationOptions(min_confidence=0.8))
        seconds = time.perf_counter() - t0
        err = camera_pose_errors(cal.rig, ref.subset(cal.rig.names))
        within = err.rotation_deg.max() <= ROTATION_DEG and err.center_m.max() <= CENTRE_M
        verdict = "within" if within else ("flagged" if cal.status.name != "OK" else "**OK but off**")
        rows.append(f"| {a}-{a + 49} | {cal.status.name} | {_cells(err.rotation_deg, err.center_m)} | "
                    f"{_cells(cal.sigma_rotation_deg, cal.sigma_center_m)} | {verdict} | {seconds:.1f} |")
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="RESULTS_calibrate.md: its section is replaced")
    args = ap.parse_args()
    root = find_data_dir(required=True)
    assert root is not None
    long = long_windows(root)
    short = short_windows(root)
    lines = [MARKER, "", "## Every window of Shelf 300-600", "",
             f"`make bench-calibrate-windows` (bench/bench_calibrate_windows.py) — {platform.machine()}, "
             f"{os.cpu_count()} cores. Camera errors against Shelf's file after one similarity; the calibration "
             "uses the OpenPose joints above confidence 0.8.", "",
             "### 150-frame windows: the reconstruction with the rig from the people vs with the file's rig", "",
             "`polypose eval shelf --frames a:b --calibration auto --json` (`agreement`). Check: median ≤ 15 mm, "
             "0 extra identity switches, PCP(auto) ≥ PCP(true) − 0.5 on 300-449.", "",
             "| frames | status | rotation ° per camera | centre cm per camera | largest σ ° / cm | "
             "joints apart, median mm | "
             "identity agreement | extra switches | people per frame, auto vs true | PCP auto vs true | s |",
             "|---|---|---|---|---|---|---|---|---|---|---|", *long, "",
             "### 50-frame windows: within 2° / 10 cm, or flagged", "",
             "The status is UNCERTAIN where a camera's σ (jackknifes of the bundle adjustment over time blocks and "
             "over joint definitions, `polypose.calibrate.checks.pose_uncertainty`) puts 2σ beyond 2° or 10 cm.", "",
             "| frames | status | rotation ° per camera | centre cm per camera | σ rotation ° | σ centre cm | verdict "
             "| s |",
             "|---|---|---|---|---|---|---|---|", *short, ""]
    publish("\n".join(lines), MARKER, args.out)


if __name__ == "__main__":
    main()
