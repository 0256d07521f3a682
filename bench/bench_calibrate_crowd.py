"""Calibration from the people in a crowd: 8 people in the simulated 31-camera Panoptic dome (issue 26's check).

    make bench-calibrate-crowd
    (= .venv/bin/python bench/bench_calibrate_crowd.py --out bench/RESULTS_calibrate.md: replaces the file's
       section that starts at MARKER, bench/sections.py)

``polypose sim --rig panoptic --people 8`` (31 cameras, 100 frames at 25 fps; the detections hold no appearance
and no tracks), extrinsics withheld; each calibration runs in a fresh process (given up after ``--timeout-s``), as
shipped and without the all-pairs re-labelling, and reports its seconds per stage and its cameras' errors against
the simulated rig after one similarity. Check: <= 1°, <= 60 s. Run alone: the timings are wall clock.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

from sections import publish

MARKER = "<!-- bench_calibrate_crowd.py -->"

CROWD_SCRIPT = """
import json, sys, time
import numpy as np
from polypose.calibrate.from_people import SelfCalibrationOptions, calibrate_from_people
from polypose.calibrate.placement import intrinsics_only
from polypose.metrics import camera_pose_errors
from polypose.sim.session import read_sim_session
dets, rig, truth, meta = read_sim_session(sys.argv[1])
t0 = time.perf_counter()
cal = calibrate_from_people(dets, intrinsics_only(rig), SelfCalibrationOptions(relabel=sys.argv[2] == "1"))
seconds = time.perf_counter() - t0
names = [n for n, p in zip(cal.rig.names, cal.placed) if p]
err = camera_pose_errors(cal.rig.subset(names), rig.subset(names)) if len(names) >= 3 else None
print(json.dumps({"seconds": seconds, "status": cal.status.name, "placed": len(names), "cameras": len(rig),
                  "stages": cal.seconds, "people": cal.n_people,
                  "rotation_deg": None if err is None else [float(np.max(err.rotation_deg)),
                                                            float(np.median(err.rotation_deg))],
                  "centre_m": None if err is None else [float(np.max(err.center_m)), float(np.median(err.center_m))]}))
"""


def crowd(people: int, timeout_s: float) -> list[str]:
    """The calibration of a simulated crowd, as shipped and without the all-pairs relabelling (its slowest step)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        session = Path(tmp) / "dome"
        subprocess.run([sys.executable, "-m", "polypose.cli", "sim", "--out", str(session), "--rig", "panoptic",
                        "--people", str(people), "--no-debug"], check=True, capture_output=True)
        for relabel, label in ((True, "as shipped"), (False, "relabel=False")):
            name = f"panoptic, {people} people, {label}"
            try:
                out = subprocess.run([sys.executable, "-c", CROWD_SCRIPT, str(session), str(int(relabel))],
                                     capture_output=True, text=True, timeout=timeout_s, check=True)
            except subprocess.TimeoutExpired:
                rows.append(f"| {name} | not finished in {timeout_s:.0f} s | | | | |")
                print(rows[-1], flush=True)
                continue
            doc = json.loads(out.stdout.strip().splitlines()[-1])
            stages = ", ".join(f"{k} {v:.1f}" for k, v in doc["stages"].items())
            rot, centre = doc["rotation_deg"], doc["centre_m"]
            rows.append(f"| {name} ({doc['people']} found) | {doc['status']} | {doc['placed']} of {doc['cameras']} | "
                        + (f"{rot[0]:.2f} (median {rot[1]:.2f}) | {centre[0] * 100:.1f} (median "
                           f"{centre[1] * 100:.1f})" if rot else "- | -") + f" | {doc['seconds']:.1f} ({stages}) |")
            print(rows[-1], flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="RESULTS_calibrate.md: its section is replaced")
    ap.add_argument("--people", type=int, default=8)
    ap.add_argument("--timeout-s", type=float, default=900.0, help="give up a calibration after this")
    args = ap.parse_args()
    rows = crowd(args.people, args.timeout_s)
    lines = [MARKER, "", f"## A crowd: {args.people} people in the simulated Panoptic dome, extrinsics withheld", "",
             f"`make bench-calibrate-crowd` (bench/bench_calibrate_crowd.py) — {platform.machine()}, "
             f"{os.cpu_count()} cores. Check: ≤ 1°, ≤ 60 s.", "",
             "| session | status | cameras placed | rotation ° max | centre cm max | s (stages) |",
             "|---|---|---|---|---|---|", *rows, ""]
    publish("\n".join(lines), MARKER, args.out)


if __name__ == "__main__":
    main()
