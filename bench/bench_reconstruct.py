"""Calibrated pipeline benchmark: frames/s of association + triangulation + tracking + filtering (no detection).

    python bench/bench_reconstruct.py --out bench/RESULTS_reconstruct.md

1. Shelf frames 300-449 with the real OpenPose detections (5 cameras, 2-4 people per view incl. fragments);
2. a synthetic Panoptic-like dome (polypose.testing.dome_rig) with people standing and drifting, 2 px noise,
   10% missing joints, 1 false positive per frame: how the cost grows with cameras and with people.
No peer of this stage installs from the registries (mvpose, 4D Association, VoxelPose are research code); their
published speeds are quoted as anchors, not measured here.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

from polypose.datasets import find_data_dir
from polypose.datasets.shelf import evaluate_shelf
from polypose.detections import Detections2D
from polypose.reconstruct import reconstruct_detections
from polypose.skeleton import COCO17
from polypose.testing import dome_rig, observe_people, random_people


def synthetic(n_cameras: int, n_people: int, T: int = 40, seed: int = 0) -> tuple[float, float, int]:
    """Frames/s, median 3D error (m) and tracks found on a synthetic dome sequence."""
    rng = np.random.default_rng(seed)
    rig = dome_rig(n_cameras)
    start = random_people(rng, n_people, half_extent_m=1.5, min_separation_m=0.8)
    vel = rng.normal(0, 0.3, (n_people, 1, 3)) * [1, 1, 0]
    obs = [observe_people(rng, rig, start + vel * t / 30, miss_rate=0.1, false_positives=1) for t in range(T)]
    P = max(o[0].shape[1] for o in obs)
    kp = np.full((n_cameras, T, P, 17, 2), np.nan)
    conf = np.zeros((n_cameras, T, P, 17))
    for t, (k, c, _, _) in enumerate(obs):
        kp[:, t, :k.shape[1]], conf[:, t, :k.shape[1]] = k, c
    dets = Detections2D(COCO17, tuple(rig.names), np.arange(T), kp, conf, np.full(kp.shape[:3], -1))
    t0 = time.perf_counter()
    recon = reconstruct_detections(dets, rig, 30.0)
    fps = T / (time.perf_counter() - t0)
    truth = np.stack([start + vel * t / 30 for t in range(T)])  # (T, K, J, 3)
    errs = []
    for p in range(len(recon.person_ids)):
        d = np.nanmedian(np.linalg.norm(recon.points_3d[:, p][:, None] - truth, axis=-1), axis=(0, 2))
        errs.append(np.nanmin(d))
    return fps, float(np.median(errs)) if errs else float("nan"), len(recon.person_ids)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    lines = [f"# Calibrated pipeline benchmark\n\n`python bench/bench_reconstruct.py` — {platform.machine()}, one "
             "process; association + triangulation + tracking + filtering, detection excluded.\n"]
    shelf = [evaluate_shelf(find_data_dir()) for _ in range(3)]
    best = max(shelf, key=lambda r: r["fps"])
    runs = ", ".join(f"{r['fps']:.0f}" for r in shelf)
    lines += ["## Shelf, frames 300-449, real OpenPose detections (5 cameras)\n",
              "| frames/s (best of 3; runs) | PCP actor 1 | PCP actor 3 | average | MPJPE mm | identity switches |",
              "|---|---|---|---|---|---|",
              f"| {best['fps']:.0f} ({runs}) | {best['pcp']['actor1']} | {best['pcp']['actor3']} | "
              f"{best['pcp']['average']} | {best['mpjpe_mm']} | {best['identity_switches']} |",
              "", "Anchors (published, not measured here): 4D Association 30 fps (C++), Chen et al. CVPR 2020 "
              "154 fps on 12 cameras; target ≥ 100 frames/s.", ""]
    print("\n".join(lines), flush=True)
    rows = ["## Synthetic dome: cost against cameras and people\n",
            "| cameras | people | frames/s | median 3D error mm | tracks found |", "|---|---|---|---|---|"]
    for cams, people in ((4, 6), (8, 6), (16, 6), (31, 6), (31, 1), (31, 2), (31, 4), (31, 8)):
        fps, err, tracks = synthetic(cams, people)
        rows.append(f"| {cams} | {people} | {fps:.1f} | {err * 1000:.1f} | {tracks} |")
        print(rows[-1], flush=True)
    text = "\n".join(lines + rows) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
