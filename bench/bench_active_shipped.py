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

import numpy as np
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
    """The agent on the demo's videos against every view through the same detector and fusion."""
    from polypose.active.env import run_sequence
    from polypose.active.live import full_reconstruction, recorded_episode
    from polypose.active.policy import PolicySelector
    from polypose.active.run import _LazyDetector, run_on_session
    from polypose.detect.blazepose import N_BODY, BlazePoseOptions
    from polypose.detections import Detections2D
    from polypose.io.calibration import read_calibration
    from polypose.io.video import open_session
    from polypose.match.appearance import N_BINS, PARTS
    from polypose.metrics import reconstruction_agreement
    from polypose.skeleton import BLAZEPOSE33

    class _All:  # every view, in order: the baseline the agent saves against
        def next_camera(self, view):  # type: ignore[no-untyped-def]
            return next(c for c in range(view.episode.n_cameras) if c not in view.path)

    session = open_session([data_root])
    rig = read_calibration(session.calibration)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    run = run_on_session(session, rig, net)
    agent_s = time.perf_counter() - t0
    names = list(session.camera_names)
    rig = rig.subset(names)
    n = min(s.n_frames for s in session.sources)
    idx = np.arange(n)
    C, P = len(names), BlazePoseOptions().max_people
    dets = Detections2D(BLAZEPOSE33, tuple(names), idx, np.full((C, n, P, N_BODY, 2), np.nan),
                        np.zeros((C, n, P, N_BODY)), np.full((C, n, P), -1, np.int64),
                        np.full((C, n, P, len(PARTS), N_BINS), np.nan))
    t0 = time.perf_counter()
    det = _LazyDetector(list(session.sources), idx, dets, BlazePoseOptions())
    ep = recorded_episode(dets, rig, 0, reveal=det, revealed=np.zeros((C, n), bool))
    res = run_sequence(ep, _All(), fixed_cameras=C)
    everything = full_reconstruction(ep, res, run.reconstruction.fps, {})
    all_s = time.perf_counter() - t0
    _ = PolicySelector
    agree = reconstruction_agreement(everything, run.reconstruction)
    return ["### The Pose2Sim two-person demo's videos (4 cameras, 100 frames): the detector on the agent's views\n",
            "| | detector calls | wall time (s) | of which detector (s) | people | joints vs every view |",
            "|---|---|---|---|---|---|",
            f"| every view (same detector, matching, fusion) | {ep.calls} | {all_s:.1f} | {det.seconds:.1f} | "
            f"{len(everything.person_ids)} | — |",
            f"| ACTOR (`polypose active run`) | {run.detector_views} ({run.detector_views / n:.2f} per frame, "
            f"{run.saving:.2f}x fewer) | {agent_s:.1f} | {run.seconds['detector']:.1f} | "
            f"{len(run.reconstruction.person_ids)} | median {agree.median_joint_mm:.1f} mm after one similarity, "
            f"identities {agree.identity_agreement * 100:.1f}% |", ""]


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
