"""Shelf, end to end on real data: calibration + real OpenPose BODY25 detections → 3D people → PCP.

What is real: the Shelf calibration, OpenPose's detections (joint candidates + part affinities, grouped
into people per view by polypose), polypose's robust triangulation, and the PCP protocol. What is not
yet polypose's: which detection is which actor across views is taken from the ground truth here (the
calibrated-pipeline issue replaces this with real cross-view association), so the PCP shows what the
triangulation reaches under a perfect association, not the full system.

    python examples/01_shelf_triangulation.py --out out/demo
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from polypose import TriangulationOptions, triangulate_rig
from polypose.datasets import find_data_dir
from polypose.datasets.shelf import load_shelf, select_actor_detections
from polypose.match.paf import candidates_to_detections
from polypose.metrics import PCP_PARTS, mpjpe, pcp
from polypose.skeleton import BODY25, SHELF14, convert_joints
from polypose.viz.rig import plot_rig_top_down


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    args = parser.parse_args()
    console = Console(width=130)
    t0 = time.perf_counter()
    rig, gt, cands = load_shelf(find_data_dir())
    dets = candidates_to_detections(cands, rig.names)
    console.print(f"Shelf: {len(rig)} cameras, {len(dets.frames)} frames of OpenPose BODY25 detections, "
                  f"{np.mean(dets.n_people):.1f} people grouped per image; ground truth for {len(gt.frames)} frames")
    kp, conf = select_actor_detections(dets, rig, gt)
    res = triangulate_rig(rig, kp, conf, TriangulationOptions(method="robust", max_reproj_error_px=15.0))
    pts, _ = convert_joints(res.points_3d, BODY25, SHELF14)
    score = pcp(pts, gt.points_3d)
    elapsed = time.perf_counter() - t0

    table = Table(title="Shelf frames 300-449, robust triangulation of real detections (GT-picked people)")
    table.add_column("actor")
    for part in PCP_PARTS:
        table.add_column(part, justify="right")
    table.add_column("PCP", justify="right")
    for a in (0, 2):
        table.add_row(str(a + 1), *(f"{v:.0f}" for v in score.per_part[a]), f"{score.per_actor[a]:.1f}")
    console.print(table)
    present = gt.present[..., None] & np.ones(25, bool)
    console.print(f"mean PCP (actors present) {score.mean:.1f} | MPJPE {mpjpe(pts, gt.points_3d) * 1000:.1f} mm | "
                  f"median reprojection {np.nanmedian(res.reproj_error_px):.2f} px | "
                  f"joints triangulated {res.ok[present].mean() * 100:.1f}% | "
                  f"mean views per joint {res.n_views[res.ok].mean():.2f} | {elapsed:.1f} s")
    console.print("anchor: 4D Association on these detections scores 100.0 (actor 1) and 96.5 (actor 3)")
    args.out.mkdir(parents=True, exist_ok=True)
    plot = plot_rig_top_down(rig, args.out / "shelf_rig.png", "Shelf rig and triangulated joints (top-down)",
                             points_3d=pts[np.isfinite(pts).all(-1)])
    console.print(f"picture: {plot}")


if __name__ == "__main__":
    main()
