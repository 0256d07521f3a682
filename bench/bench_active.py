"""ACTOR benchmark: policy overhead, environment speed, training time, and the paper's Table 1 / Fig. 2-3.

    python bench/bench_active.py --out bench/RESULTS_active.md                  # trains ACTOR and ACTOR-ob first
    python bench/bench_active.py --policy A/policy.pt --policy-ob B/policy.pt   # evaluates trained policies

Training: ``polypose.active.train`` with its defaults (600 updates of 5 active-sequences x 10 active-views, B = 10)
on simulated 3-6-person (and some 1-person) scenes in the Panoptic dome's 31 HD cameras, one torch thread.
Evaluation: the test split (mocap clips never seen in training), multi- and single-person scenes, 5 seeds, every
method on the same episodes; then the Panoptic band1 ground truth (real people) in its own rig.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from polypose.active.baselines import RandomSelector
from polypose.active.data import SceneSource, panoptic_episodes
from polypose.active.env import ActiveView, run_sequence
from polypose.active.evaluate import evaluate, plot_figures, table1
from polypose.active.policy import PolicyNet, PolicySelector
from polypose.active.train import TrainOptions, load_policy, plot_curve, train
from polypose.datasets import find_data_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sections import marked_sections


def overheads(source: SceneSource, net: PolicyNet) -> list[str]:
    """Policy time per action, environment steps per second, episode generation time."""
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    eps = [source.training(rng, i) for i in range(20)]
    gen = (time.perf_counter() - t0) / len(eps)
    ep = eps[0]
    view = ActiveView(ep, 0, budget=10)
    view.visit(ep.first_camera)
    sel = PolicySelector(net)
    for _ in range(20):
        sel.next_camera(view)
    n = 1000
    runs = []
    for _ in range(3):  # this 2-core machine is shared: report the spread
        t0 = time.perf_counter()
        for _ in range(n):
            sel.next_camera(view)
        runs.append((time.perf_counter() - t0) / n * 1000)
    steps = 0
    t0 = time.perf_counter()
    for e in eps:
        res = run_sequence(e, RandomSelector(np.random.default_rng(1)))
        steps += sum(len(p) for p in res.paths)
    env_rate = steps / (time.perf_counter() - t0)
    steps = 0
    t0 = time.perf_counter()
    for e in eps[:5]:
        res = run_sequence(e, PolicySelector(net))
        steps += sum(len(p) for p in res.paths)
    agent_rate = steps / (time.perf_counter() - t0)
    return ["## Overheads (one torch thread)\n", "| | |", "|---|---|",
            f"| policy per action (state encoding + network + camera choice), best / worst of 3 x 1000 | "
            f"{min(runs):.2f} / {max(runs):.2f} ms (target < 1 ms; paper 5 ms on a GPU) |",
            f"| environment steps/s (Random selector; matching, coverage, triangulation, fusion) | {env_rate:.0f} |",
            f"| environment + ACTOR steps/s | {agent_rate:.0f} |",
            f"| new episode (scene + detections of 31 cameras x 10 time-freezes + appearance matching) | "
            f"{gen * 1000:.0f} ms |", ""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--policy", type=Path, default=None)
    ap.add_argument("--policy-ob", type=Path, default=None)
    ap.add_argument("--work", type=Path, default=Path("out/bench-active"))
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    data = find_data_dir()
    assert data is not None
    source = SceneSource.load(data)
    val = [source.evaluation("val", k, i)[0] for k in ("multi", "single") for i in range(4)]
    lines = [f"# ACTOR benchmark\n\n`python bench/bench_active.py` — {platform.machine()}, "
             f"torch {torch.__version__}, one thread.\n"]
    nets, curves = {}, {}
    for key, path, ob in (("actor", args.policy, False), ("actor_ob", args.policy_ob, True)):
        if path is None:
            out = args.work / key
            train(source.training, val, out, TrainOptions(only_blob=ob))
            path = out / "policy.pt"
        nets[key] = load_policy(path)
        curve_file = path.parent / "curve.json"
        if curve_file.is_file():
            curves[key] = json.loads(curve_file.read_text())
            plot_curve(curves[key], args.work / f"curve_{key}.png")
    lines += ["## Training (2-core machine)\n",
              "| policy | updates | active-sequences | minutes | final batch return | completed | cameras | "
              "best validation return |", "|---|---|---|---|---|---|---|---|"]
    for key, curve in curves.items():
        last = curve[-20:]
        vals = [r["val_return"] for r in curve if "val_return" in r]
        mean = {k: float(np.mean([r[k] for r in last])) for k in ("return", "completed", "cameras")}
        lines.append(f"| {key} | {curve[-1]['update']} | {curve[-1]['update'] * 5} | "
                     f"{curve[-1]['elapsed_s'] / 60:.1f} | {mean['return']:.2f} | {mean['completed']:.2f} | "
                     f"{mean['cameras']:.2f} | {max(vals):.2f} |")
    lines.append("")
    lines += overheads(source, nets["actor"])
    print("\n".join(lines), flush=True)
    t0 = time.perf_counter()
    result = evaluate(source, nets, ("multi", "single"), args.scenes, args.seeds,
                      progress=lambda m: print(f"  {m} ({time.perf_counter() - t0:.0f} s)", flush=True))
    plot_figures(result, args.work)
    lines += [f"## Table 1 layout: test split, {args.scenes} scenes per kind x {args.seeds} seeds (mean 3D error "
              "per joint in mm; ± standard error over seeds; auto mode: mean cameras in brackets)\n",
              table1(result), ""]
    n, get = panoptic_episodes(data / "panoptic/160906_band1/hdPose3d_stage1_coco19",
                               data / "panoptic/calibration_160906.json")
    real = evaluate(source, nets, ("panoptic",), n, args.seeds, episodes=get)
    lines += [f"## Real people: Panoptic band1 ground truth ({n} active-sequences of 10 frames, 3 people), simulated "
              f"detector, {args.seeds} seeds\n", table1(real), ""]
    text = "\n".join(lines) + "\n"
    print(text)
    (args.work / "result.json").write_text(json.dumps({"test": result, "panoptic": real}, indent=1))
    if args.out:  # the sections other scripts own (bench_active_shipped.py) stay
        args.out.write_text(text.rstrip("\n") + "\n" + marked_sections(args.out))


if __name__ == "__main__":
    main()
