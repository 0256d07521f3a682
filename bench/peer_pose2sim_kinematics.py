"""Pose2Sim's own kinematics step (scaling + IK) on a TRC, run in .venv-bench by bench_kinematics.py.

    python bench/peer_pose2sim_kinematics.py TRC OUT_DIR [--height M]

Calls ``Pose2Sim.kinematics.perform_scaling`` and ``perform_IK`` (pose2sim==0.10.49, BlazePose, the simple model)
on the file as given; prints one JSON line: the .mot path and the wall time of each step.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("trc", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--pose-model", default="BlazePose")
    ap.add_argument("--height", type=float, default=1.75)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from Pose2Sim import kinematics as k

    setup = Path(k.__file__).parent / "OpenSim_Setup"
    args.out.mkdir(parents=True, exist_ok=True)
    trc = args.out / args.trc.name
    trc.write_bytes(args.trc.read_bytes())
    t0 = time.perf_counter()
    k.perform_scaling(trc, args.pose_model, args.out, setup, use_simple_model=True, subject_height=args.height)
    t1 = time.perf_counter()
    k.perform_IK(trc, args.out, setup, args.pose_model)
    t2 = time.perf_counter()
    print(json.dumps({"mot": str(args.out / (trc.stem + ".mot")), "osim": str(args.out / (trc.stem + ".osim")),
                      "scaling_s": t1 - t0, "ik_s": t2 - t1}))


if __name__ == "__main__":
    main()
