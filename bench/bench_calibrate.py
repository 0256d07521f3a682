"""Calibration from the people: time per stage, camera errors, matching purity / ARI, bundle adjustment vs aniposelib.

    make bench-calibrate
    (= .venv-bench/bin/python bench/bench_calibrate.py --out bench/RESULTS_calibrate.md --polypose-python
       .venv/bin/python: aniposelib needs the bench environment's jax; the end-to-end runs use polypose's own)

1. **Shelf** (5 cameras, OpenPose detections, no images: tracks matched by epipolar consistency), calibrated
   from frames 300-449 (the issue's check) and from all 301 detection frames 300-600; camera errors against the
   dataset's calibration after one similarity; the seconds of each stage.
2. **Pose2Sim demos end to end**: `polypose calibrate` in a fresh process on a session whose videos are links to
   the demo's and which has no detection cache (BlazePose detection + calibration), then once more (detections
   cached).
3. **Matching** (§3.1): who-is-who across views, against the geometric association with the reference calibration
   (Pose2Sim) or the projected ground truth (Shelf): purity and adjusted Rand index per time-freeze, for the
   paper's one-frame clustering (appearance of that frame only) and for our whole-video track clustering; time
   per frame.
4. **Bundle adjustment on a real problem**: the demo's matched joints (real detections, real outliers), the
   cameras turned by 3° and moved by 10 cm from polypose's result; polypose and aniposelib from the same start.

Needs the Pose2Sim demo (fetched from PyPI on first use) and ../shared/data (Shelf).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from polypose.calibrate.from_people import SelfCalibration, SelfCalibrationOptions, calibrate_from_people
from polypose.camera import Rig
from polypose.datasets import find_data_dir
from polypose.datasets.pose2sim_demo import demo_dir
from polypose.datasets.shelf import (
    IMAGE_SIZE,
    candidates_to_detections,
    read_shelf_calibration,
    read_shelf_candidates,
    read_shelf_ground_truth,
)
from polypose.detections import Detections2D
from polypose.geometry import TriangulationOptions, triangulate_rig
from polypose.geometry.bundle import bundle_adjust
from polypose.match.constrained import constrained_kmeans
from polypose.metrics import camera_pose_errors, clustering_scores
from sections import marked_sections  # bench/sections.py (the script's folder is on sys.path)


def _sigma(cal: SelfCalibration) -> str:
    """The largest σ of the cameras (rotation °, centre cm): how far the calibration says a camera could be off."""
    deg, m = cal.sigma_rotation_deg, cal.sigma_center_m
    if not np.isfinite(deg).any():
        return "-"
    return f"{np.nanmax(deg):.2f} / {np.nanmax(m) * 100:.1f}"


STAGES = ("matching", "pairs", "placement", "bundle", "refine", "world", "check", "rematch", "uncertainty")


def _window(dets: Detections2D, a: int, b: int) -> Detections2D:
    return dets.select_frames((dets.frames >= a) & (dets.frames < b))


def _errors(rig: Rig, ref: Rig) -> str:
    e = camera_pose_errors(rig, ref)
    return (" / ".join(f"{v:.2f}" for v in e.rotation_deg) + " | "
            + " / ".join(f"{v * 100:.1f}" for v in e.center_m))


def _people(n: int) -> str:
    return f"{n} person" if n == 1 else f"{n} people"


def _detection_labels(dets: Detections2D, person_of_track: dict[tuple[int, int], int]) -> np.ndarray:
    """(C, T, P) the person cluster of each detection's track (-1: none)."""
    out = np.full(dets.track_id.shape, -1)
    for (c, tid), person in person_of_track.items():
        out[c][dets.track_id[c] == tid] = person
    return out


def _per_frame_scores(pred: np.ndarray, true: np.ndarray) -> tuple[float, float, float]:
    """Pooled purity, mean per-time-freeze ARI and pooled coverage of (C, T, P) labels."""
    T = pred.shape[1]
    offset = np.arange(T)[None, :, None] * 1000  # a cluster is one person in one time-freeze
    pooled = clustering_scores(np.where(pred >= 0, pred + offset, -1), np.where(true >= 0, true + offset, -1))
    aris = [clustering_scores(pred[:, t], true[:, t]) for t in range(T)]
    ari = float(np.nanmean([s.ari for s in aris if s.n >= 2]))
    return pooled.purity, ari, pooled.coverage


def _truth_from_calibration(dets: Detections2D, ref: Rig) -> np.ndarray:
    from polypose.match import associate_frame

    C, T, P = dets.track_id.shape
    true = np.full((C, T, P), -1)
    for t in range(T):
        true[:, t] = associate_frame(ref, dets.keypoints[:, t], dets.confidence[:, t], dets.skeleton).labels
    return true


def _truth_from_shelf_gt(dets: Detections2D, ref: Rig, gt_points: np.ndarray, max_px: float = 40.0) -> np.ndarray:
    """Each detection's actor: the ground-truth person whose projected joints lie within ``max_px`` (median)."""
    from polypose.skeleton import BODY25, SHELF14, convert_joints

    C, T, P = dets.track_id.shape
    true = np.full((C, T, P), -1)
    kp, _ = convert_joints(dets.keypoints, BODY25, SHELF14)  # (C, T, P, 14, 2)
    for c, cam in enumerate(ref):
        proj = cam.project(np.nan_to_num(gt_points))  # (T, A, 14, 2)
        proj[~np.isfinite(gt_points).all(-1)] = np.nan
        with np.errstate(invalid="ignore"):
            d = np.nanmedian(np.linalg.norm(kp[c][:, :, None] - proj[:, None], axis=-1), axis=-1)  # (T, P, A)
        d = np.where(np.isfinite(d), d, np.inf)
        best = d.argmin(-1)
        true[c] = np.where(d.min(-1) < max_px, best, -1)
    return true


def _one_frame_clustering(dets: Detections2D, t: int, exact: bool = False) -> np.ndarray:
    """The paper's setting: one time-freeze, appearance only, Rules 1-3; (C, P) cluster labels."""
    assert dets.appearance is not None
    C, _, P = dets.track_id.shape
    keys, feats = [], []
    for c in range(C):
        for p in range(P):
            desc = dets.appearance[c, t, p]
            if np.isfinite(desc).all() and np.isfinite(dets.keypoints[c, t, p]).any():
                keys.append((c, p))
                feats.append(np.sqrt(desc).ravel())
    out = np.full((C, P), -1)
    if not keys:
        return out
    x, view = np.array(feats), np.array([k[0] for k in keys])
    counts = np.bincount(view, minlength=C)
    seeds = x[view == int(np.argmax(counts))]
    labels, _ = constrained_kmeans(x, view, seeds, exact=exact)
    for (c, p), lab in zip(keys, labels, strict=True):
        out[c, p] = lab
    return out


def estep_rows(rows: list[str], seed: int = 0) -> None:
    """The E-step alone, per-view Hungarian + dissolving against the integer programme, on random problems."""
    from polypose.match.constrained import assign_exact, assign_to_clusters, enforce_min_views

    rng = np.random.default_rng(seed)
    for views, people, p_seen in ((4, 2, 0.85), (5, 4, 0.85), (10, 8, 0.85), (31, 8, 0.85), (4, 6, 0.35),
                                  (10, 8, 0.25)):
        worse, gap, t_h, t_ip, n = 0, [], 0.0, 0.0, 30
        for _ in range(n):
            truth = rng.normal(0, 1, (people, 8))
            det_view, det_x = [], []
            for v in range(views):
                seen = rng.random(people) < p_seen
                for p in np.nonzero(seen)[0]:
                    det_view.append(v)
                    det_x.append(truth[p] + rng.normal(0, 0.4, 8))
                for _ in range(rng.poisson(0.3)):
                    det_view.append(v)
                    det_x.append(rng.normal(0, 1, 8))
            x, view = np.array(det_x), np.array(det_view)
            centres = truth + rng.normal(0, 0.3, truth.shape)
            cost = 0.5 * ((x[:, None] - centres[None]) ** 2).sum(-1)
            gate = float(np.percentile(cost.min(1), 80))

            def total(lab: np.ndarray, cost: np.ndarray = cost, gate: float = gate) -> float:
                return float(sum(cost[d, k] if k >= 0 else gate for d, k in enumerate(lab)))

            t0 = time.perf_counter()
            a = enforce_min_views(assign_to_clusters(cost, view, gate))
            t_h += time.perf_counter() - t0
            t0 = time.perf_counter()
            b = assign_exact(cost, view, gate)
            t_ip += time.perf_counter() - t0
            worse += total(a) > total(b) + 1e-9
            gap.append((total(a) - total(b)) / max(abs(total(b)), 1e-12))
        rows.append(f"| {views} views x {people} people, {p_seen:.0%} seen per view | {n} | {worse} | "
                    f"{np.mean(gap) * 100:.2f} | {np.max(gap) * 100:.2f} | {t_h / n * 1000:.2f} | "
                    f"{t_ip / n * 1000:.1f} |")
        print(rows[-1], flush=True)


def shelf_section(rows: list[str], match_rows: list[str], root: Path) -> None:
    shelf = root / "shelf"
    ref = read_shelf_calibration(shelf / "calibration_metres.json")
    cands = [read_shelf_candidates(shelf / "detections" / f"{c}.txt", IMAGE_SIZE, first_frame=300) for c in range(5)]
    dets = candidates_to_detections(cands, ref.names)
    gt = read_shelf_ground_truth(shelf / "gt_frames_300_449.txt", first_frame=300)
    # the halves and 50-frame windows: how few frames are enough, and whether a wrong rig says so
    for a, b in ((300, 450), (300, 601), (300, 375), (375, 450), (300, 350), (400, 450), (450, 500)):
        d = _window(dets, a, b)
        t0 = time.perf_counter()
        cal = calibrate_from_people(d, ref, SelfCalibrationOptions(min_confidence=0.8))
        total = time.perf_counter() - t0
        stages = " | ".join(f"{cal.seconds.get(s, float('nan')):.1f}" for s in STAGES)
        from polypose.datasets.shelf import evaluate_shelf

        scored = evaluate_shelf(root, calibration="auto", calibration_frames=(a, b))  # calibrates again, then scores
        rows.append(f"| Shelf {a}-{b - 1} ({b - a} frames, {_people(cal.n_people)}; PCP on 300-449: "
                    f"{scored['pcp']['average']:.2f}) | {cal.status.name} | {_sigma(cal)} | {_errors(cal.rig, ref)} | "
                    f"{total:.1f} | "
                    f"{stages} |")
        print(rows[-1], flush=True)
        if (a, b) == (300, 450):
            # 2D tracks from the calibration's own tracking (the detections hold none): recompute them alike
            from polypose.match.tracking import track_2d

            ids = np.stack([track_2d(d.keypoints[c], d.confidence[c]) for c in range(len(ref))])
            d = Detections2D(d.skeleton, d.camera_names, d.frames, d.keypoints, d.confidence, ids)
            true = _truth_from_shelf_gt(d, ref, gt.points_3d)
            purity, ari, cover = _per_frame_scores(_detection_labels(d, cal.person_of_track), true)
            per_frame = cal.seconds["matching"] / len(d.frames) * 1000
            match_rows.append(f"| Shelf 300-449 | tracks by epipolar consistency (no images) | {purity:.3f} | "
                              f"{ari:.3f} | {cover:.3f} | {per_frame:.2f} |")


def _joints_against(dets: Detections2D, rig: Rig, ref: Rig, fps: float) -> str:
    """The people reconstructed with the calibration from the people against the same pipeline with the reference.

    Each person of one is paired with the nearest of the other (after the camera-centre similarity), then one
    similarity is fitted on all paired joints of the sequence; returns the table cells: median and 90th percentile
    distance (mm) after that similarity, median after the camera-centre similarity alone, joints compared.
    """
    from scipy.optimize import linear_sum_assignment

    from polypose.geometry.similarity import align_similarity
    from polypose.reconstruct import reconstruct_detections

    ours = reconstruct_detections(dets, rig, fps).points_3d  # (T, P, J, 3)
    theirs = reconstruct_detections(dets, ref, fps).points_3d
    centres = align_similarity(rig.centers_world, ref.centers_world)
    moved = centres.apply(ours)
    with np.errstate(invalid="ignore"):
        d = np.nanmean(np.linalg.norm(moved[:, :, None] - theirs[:, None], axis=-1), axis=(0, 3))  # (P, Q)
    rows, cols = linear_sum_assignment(np.where(np.isfinite(d), d, 1e9))
    a = ours[:, rows].reshape(-1, 3)
    b = theirs[:, cols].reshape(-1, 3)
    ok = np.isfinite(a).all(-1) & np.isfinite(b).all(-1)
    fitted = align_similarity(a[ok], b[ok])
    dist = np.linalg.norm(fitted.apply(a[ok]) - b[ok], axis=-1) * 1000
    first = np.linalg.norm(centres.apply(a[ok]) - b[ok], axis=-1) * 1000
    return f"{np.median(dist):.1f} | {np.percentile(dist, 90):.1f} | {np.median(first):.1f} | {int(ok.sum())}"


def demo_section(rows: list[str], e2e_rows: list[str], match_rows: list[str], ba_rows: list[str],
                 joint_rows: list[str], python: str) -> None:
    from polypose.detect import detect_session
    from polypose.io.calibration import read_calibration
    from polypose.io.video import open_session

    for demo in ("Demo_SinglePerson", "Demo_MultiPerson"):
        src = demo_dir(demo)
        with tempfile.TemporaryDirectory() as tmp:  # a session without a detection cache
            root = Path(tmp)
            (root / "videos").mkdir()
            for video in sorted((src / "videos").glob("*.mp4")):
                os.symlink(video, root / "videos" / video.name)
            (root / "calibration.toml").write_bytes((src / "calibration.toml").read_bytes())
            walls = []
            for _ in range(2):
                t0 = time.perf_counter()
                out = subprocess.run([python, "-m", "polypose.cli", "calibrate", str(root), "--workers", "2",
                                      "--json"], capture_output=True, text=True, check=True)
                walls.append(time.perf_counter() - t0)
            doc = json.loads(out.stdout)
            cams = doc["cameras"]
            errs = (" / ".join(f"{v['rotation_error_deg']:.2f}" for v in cams.values()) + " | "
                    + " / ".join(f"{v['center_error_m'] * 100:.1f}" for v in cams.values()))
            e2e_rows.append(f"| {demo} | {walls[0]:.1f} | {walls[1]:.1f} | {doc['status']} | {errs} |")
            print(e2e_rows[-1], flush=True)
        session = open_session([src])
        assert session.calibration is not None
        ref = read_calibration(session.calibration)
        dets = detect_session(session).to_detections2d()
        t0 = time.perf_counter()
        cal = calibrate_from_people(dets, ref)
        total = time.perf_counter() - t0
        stages = " | ".join(f"{cal.seconds.get(s, float('nan')):.1f}" for s in STAGES)
        rows.append(f"| {demo} ({len(dets.frames)} frames, {_people(cal.n_people)}) | {cal.status.name} | "
                    f"{_sigma(cal)} | {_errors(cal.rig, ref)} | {total:.1f} | {stages} |")
        print(rows[-1], flush=True)
        joint_rows.append(f"| {demo} | {_joints_against(dets, cal.rig, ref, session.sources[0].fps)} |")
        print(joint_rows[-1], flush=True)
        true = _truth_from_calibration(dets, ref)
        T = len(dets.frames)
        t0 = time.perf_counter()
        one = np.stack([_one_frame_clustering(dets, t) for t in range(T)], axis=1)
        one_ms = (time.perf_counter() - t0) / T * 1000
        t0 = time.perf_counter()
        one_ip = np.stack([_one_frame_clustering(dets, t, exact=True) for t in range(T)], axis=1)
        ip_ms = (time.perf_counter() - t0) / T * 1000
        for label, pred, ms in (("one time-freeze, appearance (the paper's setting)", one, one_ms),
                                ("the same, E-steps as one integer programme (HiGHS)", one_ip, ip_ms),
                                ("whole-video tracks, appearance", _detection_labels(dets, cal.person_of_track),
                                 cal.seconds["matching"] / T * 1000)):
            purity, ari, cover = _per_frame_scores(pred, true)
            match_rows.append(f"| {demo} | {label} | {purity:.3f} | {ari:.3f} | {cover:.3f} | {ms:.2f} |")
            print(match_rows[-1], flush=True)
        if demo == "Demo_MultiPerson":
            _bundle_rows(ba_rows, cal.rig, cal.observations, ref)


def _bundle_rows(ba_rows: list[str], solved: Rig, obs: np.ndarray, ref: Rig) -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_bundle import perturbed, run_aniposelib

    start = perturbed(solved, np.random.default_rng(0))
    X0 = triangulate_rig(start, obs, None, TriangulationOptions(method="robust", max_reproj_error_px=50.0)).points_3d
    seen = np.isfinite(X0).all(-1) & (np.isfinite(obs).all(-1).sum(0) >= 2)
    X0, obs = X0[seen], obs[:, seen]
    n_obs = int(np.isfinite(obs).all(-1).sum())

    def row(name: str, rig: Rig, seconds: float | None) -> str:
        from polypose.metrics import reprojection_errors

        X = triangulate_rig(rig, obs, None, TriangulationOptions(method="dlt")).points_3d
        med = np.nanmedian(reprojection_errors(rig, X, obs))
        e = camera_pose_errors(rig, solved)
        sec = f"{seconds:.2f}" if seconds is not None else "-"
        return (f"| {name} | {sec} | {e.rotation_deg.max():.3f} | {e.center_m.max() * 1000:.1f} | {med:.2f} | "
                f"{_errors(rig, ref)} | {n_obs} |")

    ba_rows.append(row("start (polypose's rig, cameras 2-4 turned 3° and moved 10 cm)", start, None))
    for loss in ("linear", "huber"):
        from polypose.geometry.bundle import BundleAdjustOptions

        t0 = time.perf_counter()
        res = bundle_adjust(start, X0, obs, BundleAdjustOptions(loss=loss))
        ba_rows.append(row(f"polypose bundle_adjust ({loss})", res.rig, time.perf_counter() - t0))
        print(ba_rows[-1], flush=True)
    try:
        rig_a, el = run_aniposelib(start, obs)
        ba_rows.append(row("aniposelib CameraGroup.bundle_adjust (linear)", rig_a, el))
    except ImportError:
        ba_rows.append("| aniposelib | not installed (run in .venv-bench) | | | | | |")
    print(ba_rows[-1], flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--polypose-python", default=sys.executable, help="interpreter for the end-to-end runs")
    args = ap.parse_args()
    root = find_data_dir(required=True)
    assert root is not None
    rows: list[str] = []
    e2e: list[str] = []
    match: list[str] = []
    ba: list[str] = []
    joints: list[str] = []
    estep: list[str] = []
    estep_rows(estep)
    shelf_section(rows, match, root)
    demo_section(rows, e2e, match, ba, joints, args.polypose_python)
    head = ("rotation error ° per camera | centre error cm per camera | total s | "
            + " | ".join(f"{s} s" for s in STAGES))
    lines = ["# Calibration from the people", "",
             f"`python bench/bench_calibrate.py` — {platform.machine()}, {os.cpu_count()} cores, one process "
             "(detection: 2 workers). Camera errors are against the dataset's own calibration (Shelf's file, "
             "Pose2Sim's Qualisys) after one similarity for the whole rig.", "",
             "## Calibration (detections in memory)", "",
             f"| session | status | largest σ ° / cm | {head} |", "|" + "---|" * (6 + len(STAGES)),
             *rows, "",
             "## Pose2Sim demos end to end (`polypose calibrate SESSION --workers 2`, a fresh process)", "",
             "| demo | s, no detection cache | s, detections cached | status | rotation error ° | centre error cm |",
             "|---|---|---|---|---|---|", *e2e, "",
             "## 3D joints: calibrated from the people vs with the reference calibration (same pipeline, same "
             "detections)", "",
             "Issue target: within 15 mm (median) after alignment.", "",
             "| demo | median mm, one similarity on all joints | 90% mm | median mm, camera-centre similarity | "
             "joints |", "|---|---|---|---|---|", *joints, "",
             "## Who is who across views (§3.1)", "",
             "Against the geometric association with the reference calibration (Pose2Sim) or the ground truth "
             "projected into each view (Shelf, actors 1 and 3; other people unscored). Purity over all "
             "time-freezes, ARI averaged over time-freezes, coverage = share of the reference's detections that "
             "were grouped.", "",
             "| session | matching | purity | ARI | coverage | ms per frame |", "|---|---|---|---|---|---|", *match,
             "", "The E-step alone (Eq. 1 under Rules 1-3): per-view Hungarian assignments then dissolving clusters "
             "under two members (polypose's default) against one integer programme with Rule 1 as a constraint "
             "(scipy milp / HiGHS), on random problems (8-D features, centres 0.3 off the truth, a share of the "
             "people seen in each view, Poisson(0.3) false positives per view, the gate at the 80th percentile of "
             "the best costs).", "",
             "| problem | trials | Hungarian worse | mean objective gap % | max gap % | Hungarian ms | HiGHS ms |",
             "|---|---|---|---|---|---|---|", *estep, "",
             "## Bundle adjustment on the demo's real problem (Demo_MultiPerson)", "",
             "Errors against polypose's own converged rig (max over cameras) and against Qualisys (per camera); "
             "median reprojection of the DLT-triangulated joints.", "",
             "| method | seconds | max rotation ° | max centre mm | median px | vs Qualisys: ° | cm | observations |",
             "|---|---|---|---|---|---|---|---|", *ba, ""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + marked_sections(args.out))  # the other scripts' sections survive


if __name__ == "__main__":
    main()
