"""The shipped ACTOR agent: every training seed beside the shipped one, real people, real detections, work saved.

    python bench/bench_active_shipped.py --out bench/RESULTS_active.md   # its own section of that file

Needs the runs of ``scripts/train_policy.py dome`` under ``out/policies/dome/seed*/`` (every seed's Table 1 row)
and the shipped agents (``polypose.active.shipped``). Measures, in one run on this machine:

1. Table 1 (test split of the simulated dome, 4 scenes per kind x 5 seeds): every seed's ACTOR, the baselines;
   Fig. 2/3 of the shipped agent (``--work``);
2. Panoptic band1 (real people, simulated detector): the same methods;
3. Shelf (real OpenPose detections, real ground truth, ``polypose active eval --shelf``): MPJPE and PCP at 2-4
   cameras and in auto mode, the shipped agent for 5 cameras against Random, Max-Azim and the Oracle;
4. the Pose2Sim two-person demo's videos (``polypose active run``): the detector on the views the agent visits
   only, against the same detector on every view — detector calls, wall time, and the joints' distance.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from polypose.active.data import SceneSource, panoptic_episodes
from polypose.active.evaluate import (
    FIXED,
    evaluate,
    evaluate_shelf_active,
    plot_figures,
    shelf_table,
    table1,
)
from polypose.active.shipped import load_shipped, manifest, policy_for_rig
from polypose.active.train import load_policy
from polypose.datasets import find_data_dir
from sections import publish

MARKER = "<!-- bench_active_shipped.py -->"


def _row(result: dict, kind: str, label: str) -> str:  # type: ignore[type-arg]
    r = result[kind]["actor"]
    a = r["auto"]
    return (f"| {label} | {kind} | {a['error_mm']:.1f} ± {a['error_se']:.1f} ({a['cameras']:.2f}) | "
            + " | ".join(f"{r['fixed'][str(k)]['error_mm']:.1f}" for k in FIXED) + " |")


def video_saving(data_root: Path, net: object) -> list[str]:
    """The agent on the demo's videos against every view through the same detector, matching and fusion."""
    from polypose.active.run import run_on_session
    from polypose.io.calibration import read_calibration
    from polypose.io.video import open_session
    from polypose.metrics import reconstruction_agreement
    from polypose.reconstruct import reconstruct
    from polypose.reconstruction import JointStatus

    session = open_session([data_root])
    rig = read_calibration(session.calibration)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    run = run_on_session(session, rig, net)
    agent_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    every = run_on_session(session, rig, net, cameras=len(session.camera_names))  # every camera, every step
    all_s = time.perf_counter() - t0
    full = reconstruct(session)  # the calibrated pipeline on every view (detection cached in the session)
    n, C = len(run.cameras), len(session.camera_names)

    def apart(rec: object) -> str:
        a, b = reconstruction_agreement(every.reconstruction, rec), reconstruction_agreement(full, rec)
        return (f"{a.median_joint_mm:.1f} mm (identities {a.identity_agreement * 100:.1f}%) | {b.median_joint_mm:.1f} "
                f"mm (identities {b.identity_agreement * 100:.1f}%)")

    missing = float((run.reconstruction.status == JointStatus.MISSING).mean() * 100)
    return [f"### The Pose2Sim two-person demo's videos ({C} cameras, {n} frames): the detector on the agent's "
            "views\n",
            "Joints apart: median after one similarity, against the same fusion on every view and against "
            "`polypose reconstruct` (every view, recovery, tracking).\n",
            "| | detector calls | wall time (s) | of which detector (s) | people | joints vs every view | "
            "vs `polypose reconstruct` |", "|---|---|---|---|---|---|---|",
            f"| every view (`--cameras {C}`: same detector, matching, fusion) | {every.detector_views} | "
            f"{all_s:.1f} | {every.seconds['detector']:.1f} | {len(every.reconstruction.person_ids)} | — | "
            f"{reconstruction_agreement(full, every.reconstruction).median_joint_mm:.1f} mm |",
            f"| ACTOR (`polypose active run`; {missing:.1f}% of its joints never seen) | {run.detector_views} "
            f"({run.detector_views / n:.2f} per frame, {run.saving:.2f}x fewer) | {agent_s:.1f} | "
            f"{run.seconds['detector']:.1f} | {len(run.reconstruction.person_ids)} | {apart(run.reconstruction)} |",
            ""]


def main() -> None:
    """Measure and publish."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--runs", type=Path, default=Path("out/policies/dome"))
    ap.add_argument("--work", type=Path, default=Path("out/bench-active-shipped"))
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--demo", type=Path, default=None, help="the Pose2Sim Demo_MultiPerson folder (default: fetch)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    data = find_data_dir()
    assert data is not None
    source = SceneSource.load(data)
    info = manifest()["dome"]
    lines = [MARKER, f"## The shipped agent (`python bench/bench_active_shipped.py`, {platform.machine()}, "
             f"torch {torch.__version__}, one thread)\n",
             f"`scripts/train_policy.py dome`: {info['mix']}; picked: seed {info['picked_seed']} by "
             f"{info['picked_by']}; file {info['file']} {info['size_bytes'] / 1e6:.2f} MB (float16), sha256 "
             f"{info['sha256'][:16]}…\n", "| seed | best validation return | at update | minutes |",
             "|---|---|---|---|"]
    lines += [f"| {s['seed']}{' (shipped)' if s['seed'] == info['picked_seed'] else ''} | {s['best_val_return']:.3f} "
              f"| {s['best_at_update']} | {s['minutes']} |" for s in info["seeds"]]
    shipped = load_shipped("dome")
    t0 = time.perf_counter()
    log = lambda m: print(f"  {m} ({time.perf_counter() - t0:.0f} s)", flush=True)  # noqa: E731
    base = evaluate(source, {"actor": shipped}, ("multi", "single"), args.scenes, args.seeds,
                    ("actor", "random", "max_azim"), progress=log)
    plot_figures(base, args.work)
    seed_rows = []
    for s in info["seeds"]:
        path = args.runs / f"seed{s['seed']}" / "policy.pt"
        if s["seed"] == info["picked_seed"] or not path.is_file():
            continue
        r = evaluate(source, {"actor": load_policy(path)}, ("multi", "single"), args.scenes, args.seeds, ("actor",),
                     budgets=(10,), progress=log)
        seed_rows += [_row(r, k, f"actor seed {s['seed']}") for k in ("multi", "single")]
    lines += ["", f"### Table 1 layout: test split, {args.scenes} scenes per kind x {args.seeds} seeds (mm; auto: ± "
              "standard error over seeds, mean cameras in brackets); `actor` is the shipped agent (float16)\n",
              table1(base)]
    head = "| model | data | auto (cameras) | " + " | ".join(str(k) for k in FIXED) + " |"
    figures = args.work
    if args.out is not None:  # the figures go beside the results they belong to
        import shutil

        figures = args.out.parent / "figures"
        figures.mkdir(exist_ok=True)
        for name in ("fig2_error_vs_cameras.png", "fig3_error_vs_budget.png"):
            shutil.copy(args.work / name, figures / f"active_shipped_{name}")
    rel = "figures/active_shipped_" if args.out is not None else f"{args.work}/"
    lines += ["", "Every other training seed (same episodes):\n", head, "|" + "---|" * (3 + len(FIXED)), *seed_rows,
              "", "Fig. 2 (error vs cameras) and Fig. 3 (error vs budget B) of the shipped agent:\n",
              f"![Fig. 2]({rel}fig2_error_vs_cameras.png)", f"![Fig. 3]({rel}fig3_error_vs_budget.png)\n"]
    n, get = panoptic_episodes(data / "panoptic/160906_band1/hdPose3d_stage1_coco19",
                               data / "panoptic/calibration_160906.json")
    real = evaluate(source, {"actor": shipped}, ("panoptic",), n, args.seeds, ("actor", "random", "max_azim"),
                    budgets=(10,), episodes=get, progress=log)
    lines += [f"### Panoptic band1 ground truth ({n} active-sequences of 10 frames, 3 people, simulated detector, "
              f"{args.seeds} seeds): `polypose active eval --panoptic-gt ... --calibration ...`\n", table1(real), ""]
    name = policy_for_rig(5)
    shelf = evaluate_shelf_active(data, {"actor": load_shipped(name)}, seeds=args.seeds, progress=log)
    lines += [f"### Shelf, real OpenPose detections, frames 300-449 (`polypose active eval --shelf`; agent "
              f"`{name}`; {args.seeds} initial cameras; MPJPE with never-triangulated joints filled by the paper's "
              "rule, PCP of the written reconstruction)\n", shelf_table(shelf), ""]
    if args.demo is None:
        from polypose.datasets.pose2sim_demo import demo_dir

        args.demo = demo_dir("Demo_MultiPerson")
    lines += video_saving(args.demo, shipped)
    publish("\n".join(lines) + "\n", MARKER, args.out)


if __name__ == "__main__":
    main()
