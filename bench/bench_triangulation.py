"""Triangulation speed and accuracy: polypose vs Pose2Sim and aniposelib, same workload, one run, one core.

Workload: a Panoptic-like dome (polypose.testing.dome_rig), subsets of 5 / 10 / 31 cameras, random points
in a 2 m box, 2 px Gaussian noise, 20% of observations missing. Peers get the same observations (NaN =
missing); Pose2Sim's ``weighted_triangulation`` is called once per point with the views that see it, as
Pose2Sim does. The process is pinned to one core. Prints Markdown tables; ``--out`` also writes them.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import numpy as np

from polypose import TriangulationOptions, triangulate
from polypose.testing import dome_rig, observe, random_points

VIEWS = (5, 10, 31)
SIZES = (1_000, 10_000, 100_000)
NOISE_PX, MISSING = 2.0, 0.2


def best_time(fn: Callable[[], np.ndarray], repeats: int) -> tuple[float, np.ndarray]:
    """Best wall time of ``repeats`` calls (after one warm-up call) and the last result."""
    out = fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def memory_bandwidth() -> float:
    """Streaming read bandwidth of this core, bytes/s (sum over a 400 MB array)."""
    a = np.ones(50_000_000)
    a.sum()
    t = time.perf_counter()
    for _ in range(3):
        a.sum()
    return 3 * a.nbytes / (time.perf_counter() - t)


def pose2sim_runner(P: np.ndarray, x: np.ndarray, w: np.ndarray) -> Callable[[], np.ndarray] | None:
    try:
        from Pose2Sim.common import weighted_triangulation
    except Exception as exc:  # the peer is optional: report why it is absent
        print(f"Pose2Sim unavailable: {exc}", file=sys.stderr)
        return None

    def run() -> np.ndarray:
        out = np.full((x.shape[1], 3), np.nan)
        for n in range(x.shape[1]):
            ok = np.isfinite(x[:, n, 0]) & (w[:, n] > 0)
            if ok.sum() >= 2:
                q = weighted_triangulation([P[c] for c in np.nonzero(ok)[0]], x[ok, n, 0], x[ok, n, 1], w[ok, n])
                out[n] = q[:3]
        return out

    return run


def aniposelib_runner(rig, x: np.ndarray) -> Callable[[], np.ndarray] | None:  # type: ignore[no-untyped-def]
    try:
        import cv2
        from aniposelib.cameras import Camera as ACamera
        from aniposelib.cameras import CameraGroup
    except Exception as exc:
        print(f"aniposelib unavailable: {exc}", file=sys.stderr)
        return None
    cams = [ACamera(name=c.name, size=c.image_size, matrix=c.K, dist=c.dist[:4],
                    rvec=cv2.Rodrigues(np.asarray(c.R_cam_from_world))[0].ravel(), tvec=c.t_cam_from_world)
            for c in rig]
    group = CameraGroup(cams)
    # aniposelib works in normalized coordinates: undistort=True applies K^-1 (and the zero distortion)
    return lambda: np.asarray(group.triangulate(x, undistort=True, progress=False))


def error_mm(est: np.ndarray, X: np.ndarray) -> float:
    return float(np.nanmean(np.linalg.norm(est - X, axis=-1)) * 1000)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path)
    parser.add_argument("--quick", action="store_true", help="smaller workload (smoke run)")
    args = parser.parse_args()
    sizes = (1_000, 10_000) if args.quick else SIZES
    rng = np.random.default_rng(0)
    dome = dome_rig(31)
    bw = memory_bandwidth()
    lines = [
        "# Triangulation benchmark",
        "",
        f"`python bench/bench_triangulation.py` — {platform.processor() or platform.machine()}, one core, "
        f"numpy {np.__version__}; {NOISE_PX:.0f} px noise, {MISSING:.0%} missing; points/s (mean 3D error mm).",
        f"Measured streaming bandwidth {bw / 1e9:.1f} GB/s; memory-bound limit = bandwidth / (24 B x views)"
        " (x, y, confidence as float64 per view).",
        "",
    ]
    header = "| views | points | polypose dlt | polypose dlt unweighted | polypose robust | polypose pairwise | " \
             "aniposelib triangulate | " \
             "Pose2Sim weighted_triangulation | dlt / aniposelib | dlt / Pose2Sim | dlt % of memory limit |"
    lines += [header, "|" + "---|" * 11]
    for views in VIEWS:
        rig = dome if views == 31 else dome.subset(list(range(0, 31, 31 // views))[:views])
        P = rig.projection_matrices
        for n in sizes:
            X = random_points(rng, n)
            x, w = observe(rig, X, rng, NOISE_PX, MISSING)
            reps = 5 if n <= 10_000 else 3
            cells, rates = [], {}
            for method, weighted in (("dlt", True), ("dlt", False), ("robust", True), ("pairwise", True)):
                m = n if method != "pairwise" or views < 31 else min(n, 10_000)
                opts = TriangulationOptions(method=method, max_reproj_error_px=4 * NOISE_PX,  # type: ignore[arg-type]
                                            weighted=weighted)
                dt, res = best_time(lambda o=opts, m=m, x=x, w=w, P=P: triangulate(x[:, :m], P, w[:, :m], o).points_3d,
                                    reps)
                rates[method if weighted else "unweighted"] = m / dt
                cells.append(f"{m / dt / 1e6:.2f} M ({error_mm(res, X[:m]):.1f})")
            n_ani, n_p2s = min(n, 10_000), min(n, 2_000)
            peers = (("ani", n_ani, aniposelib_runner(rig, x[:, :n_ani])),
                     ("p2s", n_p2s, pose2sim_runner(P, x[:, :n_p2s], w[:, :n_p2s])))
            for key, m, runner in peers:
                if runner is None:
                    cells.append("n/a")
                    continue
                dt, res = best_time(runner, 1)
                rates[key] = m / dt
                cells.append(f"{m / dt / 1e3:.1f} k ({error_mm(res, X[:m]):.1f})")
            ratio = [f"{rates['dlt'] / rates[k]:.0f}x" if k in rates else "n/a" for k in ("ani", "p2s")]
            limit = bw / (24 * views)
            lines.append(f"| {views} | {n:,} | " + " | ".join(cells) + f" | {ratio[0]} | {ratio[1]} | "
                         f"{100 * rates['dlt'] / limit:.0f}% of {limit / 1e6:.0f} M |")
            print(lines[-1], flush=True)
    lines += ["", "Peers run on at most 10,000 (aniposelib) and 2,000 (Pose2Sim) points per cell; their rate is "
              "per point, so the ratio holds. aniposelib's RANSAC is not run: it enumerates 2^N view subsets."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
