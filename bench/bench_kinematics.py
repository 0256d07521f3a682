"""Kinematics benchmark: polypose's OpenSim scaling + IK against Pose2Sim's own kinematics step, same markers.

    python bench/bench_kinematics.py --out bench/RESULTS_kinematics.md --peer-python .venv-bench/bin/python
        [--input out/demo]

For each person of the demo's reconstruction (`make demo`): `polypose kinematics` writes the markers it gives
OpenSim (`<stem>_p<id>_markers.trc`, BlazePose names, y up) and its angles; Pose2Sim 0.10.49's
``perform_scaling`` + ``perform_IK`` (bench/peer_pose2sim_kinematics.py, in the peers' environment) run on that
same TRC with the same model and setup files. Compared: the joint angles (RMS difference over the frames, per
coordinate), the IK marker RMS, the largest change of an angle between consecutive frames, the wall time. polypose
runs three times: as it is by default (the torso's width scaled by the shoulders: a model no longer quite
Pose2Sim's; a temporal term in the IK), with Pose2Sim's scaling setup as it is (``--no-torso-width``), and with
Pose2Sim's setup and no temporal term (``--no-torso-width --smoothing 0``: OpenSim's IK alone, as Pose2Sim), which
isolates what the choice of scaling frames (polypose's straightest vs Pose2Sim's trimmed means) changes. The
body-marker RMS leaves out the head's markers (nose, eyes), whose place on the head is the detector's, not an
anatomical landmark.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from polypose.kinematics.solve import SMOOTHING_WEIGHT

# the angles the report draws (and clinicians read): pelvis, hips, knees, ankles, shoulders, elbows
MAIN = ("pelvis_tilt", "pelvis_list", "pelvis_rotation", "hip_flexion_r", "hip_adduction_r", "hip_rotation_r",
        "hip_flexion_l", "hip_adduction_l", "hip_rotation_l", "knee_angle_r", "knee_angle_l", "ankle_angle_r",
        "ankle_angle_l", "arm_flex_r", "arm_add_r", "arm_rot_r", "arm_flex_l", "arm_add_l", "arm_rot_l",
        "elbow_flex_r", "elbow_flex_l")
TARGET_DEG = 2.0
HEAD_MARKERS = ("Nose", "LEye", "REye")  # BlazePose's markers on the model's head


def read_mot(path: Path) -> tuple[list[str], np.ndarray]:
    """Column names (after time) and the (T, 1 + C) values of an OpenSim .mot/.sto file."""
    lines = path.read_text().splitlines()
    end = next(i for i, line in enumerate(lines) if line.strip() == "endheader")
    cols = lines[end + 1].split("\t")
    data = np.array([[float(x) for x in line.split()] for line in lines[end + 2:] if line.strip()])
    return cols[1:], data


def compare(ours: Path, theirs: Path) -> dict[str, float]:
    a_cols, a = read_mot(ours)
    b_cols, b = read_mot(theirs)
    n = min(len(a), len(b))
    rot = [c for c in a_cols if c in b_cols and not c.endswith(("_tx", "_ty", "_tz"))]
    diff = {c: float(np.sqrt(np.mean((a[:n, 1 + a_cols.index(c)] - b[:n, 1 + b_cols.index(c)]) ** 2))) for c in rot}
    main = [diff[c] for c in MAIN if c in diff]
    worst = max(diff, key=diff.__getitem__)
    return {"main_rms_deg": float(np.sqrt(np.mean(np.square(main)))), "all_rms_deg":
            float(np.sqrt(np.mean(np.square(list(diff.values()))))), "worst": worst, "worst_deg": diff[worst]}


def max_step(path: Path) -> tuple[float, str]:
    cols, v = read_mot(path)
    rot = [i for i, c in enumerate(cols) if not c.endswith(("_tx", "_ty", "_tz"))]
    steps = np.abs(np.diff(v[:, 1:], axis=0))[:, rot]
    j = int(np.argmax(steps.max(axis=0)))
    return float(steps.max()), cols[rot[j]]


def ours(recon_json: Path, out: Path, smoothing: float, *flags: str) -> tuple[dict, float]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "polypose.cli", "kinematics", str(recon_json), "--out", str(out),
                           "--smoothing", str(smoothing), *flags, "--json"], capture_output=True, text=True,
                          check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])["people"], time.perf_counter() - t0


def body_rms_median(errors_csv: Path) -> float:
    """Median over frames of the RMS marker error without the head's markers, from `*_ik_errors.csv`."""
    head = errors_csv.read_text().splitlines()[0].split(",")
    data = np.genfromtxt(errors_csv, delimiter=",", skip_header=1)
    body = [i for i, n in enumerate(head) if i >= 4 and n not in HEAD_MARKERS]
    return float(np.median(np.sqrt(np.nanmean(data[:, body] ** 2, axis=1))))


def nose_ahead(at: dict[str, np.ndarray]) -> np.ndarray:
    """How far (m) the nose is ahead of the shoulders' midpoint in the trunk's own frame, per frame.

    ``at``: marker → (T, 3) positions, y up. The trunk's frame: up from the hips' midpoint to the shoulders',
    lateral from the left shoulder to the right, forward their cross product."""
    mid = (at["LShoulder"] + at["RShoulder"]) / 2
    up = mid - (at["LHip"] + at["RHip"]) / 2
    lateral = at["RShoulder"] - at["LShoulder"]
    forward = np.cross(up, lateral)
    forward /= np.linalg.norm(forward, axis=-1, keepdims=True)
    return np.asarray(((at["Nose"] - mid) * forward).sum(-1))


def nose_ahead_markers(trc: Path) -> tuple[float, float]:
    """5th and 95th percentiles over frames of :func:`nose_ahead` for the markers of a TRC."""
    lines = trc.read_text().splitlines()
    names = lines[3].split("\t")[2::3]
    rows = [[float(x) if x else np.nan for x in line.split("\t")[2:]] for line in lines[5:] if line.strip()]
    X = np.array(rows).reshape(len(rows), -1, 3)
    lo, hi = np.nanpercentile(nose_ahead({n: X[:, i] for i, n in enumerate(names)}), [5, 95])
    return float(lo), float(hi)


def nose_ahead_model(osim_file: Path) -> float:
    """The most :func:`nose_ahead` of a scaled model over its neck's range of motion (the rest in its default pose)."""
    from polypose.kinematics.solve import opensim_module

    osim = opensim_module()
    model = osim.Model(str(osim_file))
    state = model.initSystem()
    coords = [model.getCoordinateSet().get(c) for c in ("neck_flexion", "neck_bending", "neck_rotation")]
    markers = model.getMarkerSet()
    best = -np.inf
    for q in np.stack(np.meshgrid(*[np.linspace(c.getRangeMin(), c.getRangeMax(), 9) for c in coords]), -1
                      ).reshape(-1, 3):
        for c, v in zip(coords, q, strict=True):
            c.setValue(state, float(v), False)
        model.realizePosition(state)
        at = {n: np.array(markers.get(n).getLocationInGround(state).to_numpy())[None]
              for n in ("Nose", "LShoulder", "RShoulder", "LHip", "RHip")}
        best = max(best, float(nose_ahead(at)[0]))
    return best


def peer(python: str, trc: Path, out: Path) -> tuple[dict, float, np.ndarray]:
    t0 = time.perf_counter()
    proc = subprocess.run([python, str(Path(__file__).with_name("peer_pose2sim_kinematics.py")), str(trc), str(out)],
                          capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    _, err = read_mot(out / "_ik_marker_errors.sto")
    return json.loads(proc.stdout.strip().splitlines()[-1]), wall, err[:, 2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/RESULTS_kinematics.md"))
    ap.add_argument("--input", type=Path, default=Path("out/demo"))
    ap.add_argument("--peer-python", default=".venv-bench/bin/python")
    args = ap.parse_args()
    recon_json = args.input / "reconstruction.json"
    if not recon_json.is_file():
        sys.exit(f"bench_kinematics: {recon_json} not found: run `make demo` first")
    work = Path(tempfile.mkdtemp(prefix="bench_kinematics_"))
    default, t_default = ours(recon_json, work / "polypose", SMOOTHING_WEIGHT)
    smooth, t_smooth = ours(recon_json, work / "polypose_setup", SMOOTHING_WEIGHT, "--no-torso-width")
    plain, t_plain = ours(recon_json, work / "polypose_plain", 0.0, "--no-torso-width")
    rows = ["| person | method | IK marker RMS cm (median / p95) | body markers cm (median) | largest step ° "
            "(coordinate) | angles vs Pose2Sim: main RMS ° | all RMS ° | worst coordinate ° | wall s |",
            "|---|---|---|---|---|---|---|---|---|"]
    reach = []
    for pid in sorted(default, key=int):
        trc = Path(smooth[pid]["mot"]).with_name(Path(smooth[pid]["mot"]).stem + "_markers.trc")
        lo, hi = nose_ahead_markers(trc)
        reach.append(f"person {pid} {100 * lo:.1f}–{100 * hi:.1f} cm (the model at most "
                     f"{100 * nose_ahead_model(Path(default[pid]['osim'])):.1f} cm)")
        p2s, t_peer, p2s_rms = peer(args.peer_python, trc, work / f"pose2sim_p{pid}")
        p2s_mot = Path(p2s["mot"])
        step, coord = max_step(p2s_mot)
        rows.append(f"| {pid} | Pose2Sim 0.10.49 (scaling + IK tool) | {100 * np.median(p2s_rms):.2f} / "
                    f"{100 * np.percentile(p2s_rms, 95):.2f} | — | {step:.1f} ({coord}) | — | — | — | "
                    f"{p2s['scaling_s'] + p2s['ik_s']:.1f} (process {t_peer:.1f}) |")
        for label, res, wall in ((f"polypose, default (torso width, temporal term {SMOOTHING_WEIGHT:g})", default,
                                  t_default),
                                 ("polypose --no-torso-width (Pose2Sim's setup)", smooth, t_smooth),
                                 ("polypose --no-torso-width --smoothing 0", plain, t_plain)):
            r = res[pid]
            step, coord = max_step(Path(r["mot"]))
            c = compare(Path(r["mot"]), p2s_mot)
            rows.append(f"| {pid} | {label} | {100 * r['marker_rms_m_median']:.2f} / {100 * r['marker_rms_m_p95']:.2f}"
                        f" | {100 * body_rms_median(Path(r['ik_errors_csv'])):.2f}"
                        f" | {step:.1f} ({coord}) | {c['main_rms_deg']:.2f} | {c['all_rms_deg']:.2f} | "
                        f"{c['worst']} {c['worst_deg']:.1f} | {wall / len(res):.1f} (process, per person) |")
    lines = [
        "# Kinematics benchmark: polypose against Pose2Sim's kinematics step",
        "",
        f"`python bench/bench_kinematics.py` — {platform.machine()}, OpenSim 4.6, the model "
        f"Model_Pose2Sim_simple.osim and the BlazePose marker set, scaling and IK setups of pose2sim 0.10.49; input "
        f"`{recon_json}` (the two-person demo, 100 frames at 60 fps); the same marker file for both tools.",
        "",
        *rows,
        "",
        f"main: the {len(MAIN)} angles the report draws (pelvis, hips, knees, ankles, shoulders, elbows); all: every "
        f"rotational coordinate (wrists and toes included). Target: within {TARGET_DEG:g}° RMS of Pose2Sim. The "
        "largest step is the largest change of any angle between consecutive frames (target ≤ 30°). "
        "polypose's wall time includes starting the process and OpenSim; Pose2Sim's first figure is its two steps "
        "alone.",
        "",
        "The head's markers: how far the nose is ahead of the shoulders' midpoint, in the trunk's frame (5th–95th "
        f"percentile over the frames; the scaled model over its neck's range of motion): {'; '.join(reach)}. A nose "
        "the model cannot reach is the detector's face points wandering over the head (the demo's person 0 wears a "
        "swim cap and his face is pixelated in the videos: in some views the points land on the chin or a cheek); no "
        "pose of the model follows them, hence the gap between all markers and the body markers.",
        "",
    ]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
