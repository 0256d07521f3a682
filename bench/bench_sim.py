"""Simulator benchmark: time-freezes per second, the occlusion statistics, simulated against real Shelf.

    python bench/bench_sim.py --out bench/RESULTS_sim.md

1. Speed: the real Panoptic dome (31 HD cameras) with 6 mocap people; one time-freeze = projection + visibility
   (capsule occlusion) + the detector model for every camera, person and joint (PANOPTIC19, the ACTOR joints).
   Batched (a whole scene per call, as an environment would step through an episode) and one freeze per call.
2. Occlusion: the fraction of the Panoptic band1 ground-truth joints (20 frames, 3 people) the model calls
   hidden, per HD camera; and where the real OpenPose misses on Shelf, by the model's visibility.
3. Simulated Shelf sessions (mocap people, the fitted OpenPose model) through the calibrated pipeline, against the
   real Shelf result (bench_reconstruct: PCP 98.5); and Shelf's own people through the model and the pipeline.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

from polypose.datasets import find_data_dir
from polypose.datasets.panoptic import read_panoptic_poses
from polypose.metrics import pcp
from polypose.reconstruct import reconstruct_detections
from polypose.sim import SceneOptions, named_rig, shipped_model, simulate
from polypose.sim.detector import simulate_detections
from polypose.sim.evaluate import evaluate_against_truth
from polypose.sim.fit import fit_openpose_shelf, shelf_fit_data
from polypose.sim.occlusion import Visibility, joint_visibility, stature
from polypose.sim.scene import default_clip_paths, load_clips, make_scene
from polypose.sim.session import ground_truth_reconstruction
from polypose.skeleton import PANOPTIC19, SHELF14


def speed(data: Path) -> list[str]:
    """Time-freezes per second on the 31-camera dome with 6 people."""
    rig = named_rig("panoptic", data)
    clips = load_clips(default_clip_paths(data), 25.0)
    scene = make_scene(rig, clips, SceneOptions(n_people=6, duration_s=20.0, seed=0))
    people = scene.in_skeleton(PANOPTIC19)  # (500, 6, 19, 3)
    heights = np.broadcast_to(scene.heights_m, people.shape[:2])
    model = shipped_model()
    rng = np.random.default_rng(0)
    simulate_detections(rng, rig.rig, people[:2], PANOPTIC19, model, heights_m=heights[:2])  # compile
    rows = ["| call | time-freezes | visibility only /s (best of 3) | + detector model /s (best of 3) |",
            "|---|---|---|---|"]
    for label, batch in (("whole scene per call", len(people)), ("50 per call", 50), ("one per call", 1)):
        n = min(len(people), 500 if batch > 1 else 200)
        vis_rate = full_rate = 0.0
        for _ in range(3):  # best of 3: this 2-core machine is shared and noisy
            t0 = time.perf_counter()
            for s in range(0, n, batch):
                joint_visibility(rig.rig, people[s:s + batch], PANOPTIC19, heights[s:s + batch])
            vis_rate = max(vis_rate, n / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            for s in range(0, n, batch):
                simulate_detections(rng, rig.rig, people[s:s + batch], PANOPTIC19, model,
                                    heights_m=heights[s:s + batch])
            full_rate = max(full_rate, n / (time.perf_counter() - t0))
        rows.append(f"| {label} | {n} | {vis_rate:.0f} | {full_rate:.0f} |")
        print(rows[-1], flush=True)
    return ["## Speed: Panoptic dome, 31 HD cameras x 6 people x 19 joints (target ≥ 1000 time-freezes/s)\n",
            *rows, ""]


def occlusion(data: Path) -> list[str]:
    """Per HD camera, the share of band1 joints the model calls hidden; Shelf misses by visibility."""
    rig = named_rig("panoptic", data).rig
    gt = read_panoptic_poses(data / "panoptic/160906_band1/hdPose3d_stage1_coco19")
    vis, _ = joint_visibility(rig, gt.points_3d, PANOPTIC19, stature(gt.points_3d))  # (31, 20, 3, 19)
    rows = ["| HD camera | in image % | hidden by others % | self-hidden % | (of the joints in the image) |",
            "|---|---|---|---|---|"]
    totals = np.zeros(3)
    for c, cam in enumerate(rig):
        v = vis[c][vis[c] != Visibility.MISSING]
        inside = np.isin(v, (Visibility.VISIBLE, Visibility.OCCLUDED, Visibility.SELF_OCCLUDED))
        occ = (v == Visibility.OCCLUDED).sum() / max(inside.sum(), 1)
        self_ = (v == Visibility.SELF_OCCLUDED).sum() / max(inside.sum(), 1)
        totals += [inside.mean(), occ, self_]
        rows.append(f"| {cam.name} | {inside.mean() * 100:.0f} | {occ * 100:.1f} | {self_ * 100:.1f} | |")
    totals /= len(rig)
    rows.append(f"| **mean** | {totals[0] * 100:.0f} | {totals[1] * 100:.1f} | {totals[2] * 100:.1f} | |")
    model, _ = fit_openpose_shelf(data)
    n = model.counts
    shelf = ["", "Where the real OpenPose misses on Shelf (frames 300-449, 5 cameras, joints of matched people away "
             "from the border), by the model's visibility of the ground truth:", "",
             "| visibility | joints | OpenPose missed % |", "|---|---|---|"]
    for state in ("visible", "occluded", "self_occluded"):
        shelf.append(f"| {state} | {n[f'joints_{state}']} | {model.miss_rate[state] * 100:.1f} |")
    shelf.append(f"| within {model.border_margin} person heights of the border | {n['joints_near_border']} | "
                 f"{model.border_miss_rate * 100:.1f} |")
    return ["## Occlusion: Panoptic band1 ground truth (20 frames, 3 people) seen by the 31 HD cameras\n", *rows,
            *shelf, ""]


def shelf_pcp(data: Path, seeds: int = 5) -> list[str]:
    """Simulated Shelf sessions reconstructed by the calibrated pipeline."""
    rig = named_rig("shelf", data)
    clips = load_clips(default_clip_paths(data), 25.0)
    rows = ["| seed | people | clips | PCP % | MPJPE mm | identity switches |", "|---|---|---|---|---|---|"]
    pcps = []
    for seed in range(seeds):
        sim = simulate(rig, clips, SceneOptions(n_people=3, duration_s=6.0, seed=seed))
        recon = reconstruct_detections(sim.detections.detections, rig.rig, sim.scene.fps)
        r = evaluate_against_truth(recon, ground_truth_reconstruction(sim))
        pcps.append(r["pcp"]["average"])
        rows.append(f"| {seed} | 3 | {', '.join(sim.scene.clips)} | {r['pcp']['average']:.1f} | {r['mpjpe_mm']:.1f} | "
                    f"{r['identity_switches']} |")
        print(rows[-1], flush=True)
    rows.append(f"| **mean** | | | {np.mean(pcps):.1f} | | |")
    own = ["", "Shelf's own people (ground truth of frames 300-449 plus the people it leaves out) seen through the "
           "fitted model (SHELF14 detections) and reconstructed: the detector model alone, without the mocap scenes:",
           "", "| seed | PCP actor 1 | PCP actor 3 | average |", "|---|---|---|---|"]
    fit = shelf_fit_data(data)
    everyone = np.concatenate([fit.people, fit.others], axis=1)
    for seed in range(3):
        sim_d = simulate_detections(np.random.default_rng(seed), fit.rig, everyone, SHELF14, shipped_model())
        score = pcp(reconstruct_detections(sim_d.detections, fit.rig, 25.0).points_3d, fit.people)
        own.append(f"| {seed} | {score.per_actor[0]:.1f} | {score.per_actor[2]:.1f} | {score.mean:.1f} |")
        print(own[-1], flush=True)
    return ["## Simulated Shelf (mocap people, fitted OpenPose model, 150 frames each) vs the real Shelf PCP 98.5\n",
            *rows, *own, ""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    data = find_data_dir()
    assert data is not None
    lines = [f"# Simulator benchmark\n\n`python bench/bench_sim.py` — {platform.machine()}, "
             f"{platform.python_version()}, numba threads as available.\n"]
    lines += speed(data) + occlusion(data) + shelf_pcp(data)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
