"""Bundle adjustment: polypose against aniposelib on the same problem, same run (RESULTS.md §2's set-up).

    .venv-bench/bin/python bench/bench_bundle.py --out bench/RESULTS_bundle.md

The Shelf rig, 11,909 points from its ground truth (jittered copies), seen with 2 px noise and 20% missing
(~47k observations); cameras 2-5 perturbed by 3° and 10 cm, points by 5 cm. Both start from the same cameras
and points; errors are measured after one similarity alignment to the true rig. aniposelib optimises
extrinsics only here (``only_extrinsics=True``), like polypose.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from polypose.camera import Rig
from polypose.datasets import find_data_dir
from polypose.datasets.shelf import load_shelf
from polypose.geometry.bundle import BundleAdjustOptions, bundle_adjust
from polypose.metrics import camera_pose_errors


def problem(seed: int = 0) -> tuple[Rig, Rig, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rig, gt, _ = load_shelf(find_data_dir())
    X = gt.points_3d[np.isfinite(gt.points_3d).all(-1)]
    X = np.concatenate([X + rng.normal(0, 0.02, X.shape) for _ in range(4)])[:11909]
    obs = rig.project(X) + rng.normal(0, 2.0, (len(rig), len(X), 2))
    obs[rng.random(obs.shape[:2]) < 0.2] = np.nan
    seen = np.isfinite(obs).all(-1).sum(0) >= 2  # aniposelib crashes on a point fewer than two cameras see
    X, obs = X[seen], obs[:, seen]
    return rig, perturbed(rig, rng), X + rng.normal(0, 0.05, X.shape), obs


def perturbed(rig: Rig, rng: np.random.Generator, deg: float = 3.0, metres: float = 0.1) -> Rig:
    """Every camera but the first turned by ~``deg`` and moved by ~``metres`` (random directions)."""
    cams = [rig[0]]
    for c in list(rig)[1:]:
        dR = Rotation.from_rotvec(rng.normal(0, 1, 3) / np.sqrt(3) * np.radians(deg)).as_matrix()
        C = c.center_world + rng.normal(0, metres / np.sqrt(3), 3)
        R = dR @ c.R_cam_from_world
        cams.append(replace(c, R_cam_from_world=R, t_cam_from_world=-R @ C))
    return Rig(tuple(cams))


def run_aniposelib(start: Rig, obs: np.ndarray) -> tuple[Rig, float]:
    from aniposelib.cameras import Camera, CameraGroup

    cams = [Camera(matrix=c.K, dist=c.dist, size=c.image_size, rvec=Rotation.from_matrix(c.R_cam_from_world)
                   .as_rotvec(), tvec=c.t_cam_from_world, name=c.name) for c in start]
    group = CameraGroup(cams)
    t0 = time.perf_counter()
    group.bundle_adjust(obs, loss="linear", only_extrinsics=True, verbose=False)
    elapsed = time.perf_counter() - t0
    out = [replace(c, R_cam_from_world=Rotation.from_rotvec(a.get_rotation()).as_matrix(),
                   t_cam_from_world=np.asarray(a.get_translation(), float)) for c, a in zip(start, group.cameras,
                                                                                           strict=True)]
    return Rig(tuple(out)), elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    truth, start, X0, obs = problem()
    rows = ["| method | seconds | max rotation error ° | max centre error mm | observations |", "|---|---|---|---|---|"]
    n_obs = int(np.isfinite(obs).all(-1).sum())
    before = camera_pose_errors(start, truth)
    rows.append(f"| start | - | {before.rotation_deg.max():.3f} | {before.center_m.max() * 1000:.1f} | {n_obs} |")
    for loss in ("linear", "huber"):
        t0 = time.perf_counter()
        res = bundle_adjust(start, X0, obs, BundleAdjustOptions(loss=loss))
        el = time.perf_counter() - t0
        e = camera_pose_errors(res.rig, truth)
        rows.append(f"| polypose bundle_adjust ({loss}) | {el:.2f} | {e.rotation_deg.max():.3f} | "
                    f"{e.center_m.max() * 1000:.1f} | {n_obs} |")
        print(rows[-1], flush=True)
    try:
        rig_a, el_a = run_aniposelib(start, obs)
        e = camera_pose_errors(rig_a, truth)
        rows.append(f"| aniposelib CameraGroup.bundle_adjust (linear) | {el_a:.2f} | {e.rotation_deg.max():.3f} | "
                    f"{e.center_m.max() * 1000:.1f} | {n_obs} |")
    except ImportError:
        rows.append("| aniposelib | not installed (run in .venv-bench) | | | |")
    text = ("# Bundle adjustment benchmark\n\n`python bench/bench_bundle.py` — Shelf rig, one process.\n\n"
            + "\n".join(rows) + "\n")
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
