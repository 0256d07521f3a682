"""Train the ACTOR agents that ship with polypose, reproducibly, and ship the one validation picks.

    python scripts/train_policy.py dome --seeds 0 1 2 --jobs 2     # ≈ 20 min per seed on one core
    python scripts/train_policy.py shelf --seeds 0 1 2 --jobs 2    # fine-tunes the shipped dome agent
    python scripts/train_policy.py dome --ship-only                # pick among finished runs, write the package file

Each seed trains in its own process (one torch thread) into ``out/policies/<rig>/seed<S>/`` (resumable:
``polypose.active.train`` checkpoints). The shipped agent is the seed with the highest **validation return**
(annotation-free: the validation episodes' rewards, never a test scene's or band1's error); its weights are
written as a float16 state dict to ``src/polypose/active/policies/<rig>.pt`` and listed with their sha256, the
training mix and every seed's validation return in ``src/polypose/active/policies/manifest.json``
(``polypose.active.shipped`` verifies the hash on every load).

The training mixes (``MIXES``): what each shipped agent is trained on, written into the manifest.
"""

from __future__ import annotations

import argparse
import functools
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MIXES = {
    # the Panoptic dome (31 HD cameras), mocap people of the train split, 3-6 people or one
    "dome": {"rig": "panoptic", "updates": 400, "single_fraction": 0.4, "learning_rate": 1e-4, "init": None,
             "validate_every": 25, "budget": 10},
    # the Shelf's 5 cameras (simulated from its calibration), fine-tuned from the shipped dome agent
    # (budget 5: every camera once; a bigger budget on 5 cameras only teaches the revisit penalty)
    "shelf": {"rig": "shelf", "updates": 200, "single_fraction": 0.25, "learning_rate": 5e-5, "init": "dome",
              "validate_every": 25, "budget": 5, "fps": 25.0},
}


def train_one(name: str, seed: int, out: Path, data: Path | None, init: Path | None = None) -> None:
    """One seed of one mix, in this process."""
    import torch

    from polypose.active.data import SceneSource
    from polypose.active.shipped import shipped_policy_path
    from polypose.active.train import TrainOptions, train
    from polypose.datasets import find_data_dir

    torch.set_num_threads(1)
    mix = MIXES[name]
    source = SceneSource.load(data or find_data_dir(required=True) or Path("."), mix["rig"],
                              fps=mix.get("fps", 2.0))
    val = [source.evaluation("val", kind, i)[0] for kind in ("multi", "single") for i in range(6)]
    opts = TrainOptions(updates=mix["updates"], learning_rate=mix["learning_rate"], seed=seed,
                        validate_every=mix["validate_every"], budget=mix["budget"])
    if init is None and mix["init"]:
        init = shipped_policy_path(mix["init"])
    t0 = time.perf_counter()

    def report(state) -> None:  # type: ignore[no-untyped-def]
        if state.update % 25 == 0:
            row = state.curve[-1]
            print(f"{name} seed {seed}: update {state.update}/{opts.updates} return {row['return']:+.2f} "
                  f"val {row.get('val_return', float('nan')):+.2f} {time.perf_counter() - t0:.0f} s", flush=True)

    train(functools.partial(source.training, single_fraction=mix["single_fraction"]), val, out, opts, report,
          init)


def ship(name: str, runs: Path) -> Path:
    """Pick the seed with the best validation return and write the package file and its manifest entry."""
    import torch

    from polypose.active.shipped import POLICY_DIR, write_shipped

    rows = []
    for seed_dir in sorted(runs.glob("seed*")):
        policy = seed_dir / "policy.pt"
        if not policy.is_file():
            continue
        doc = torch.load(policy, weights_only=False)
        curve = json.loads((seed_dir / "curve.json").read_text())
        best = max((r for r in curve if "val_return" in r), key=lambda r: r["val_return"])
        best_val = round(float(doc["state"]["best_val_return"]), 4)
        rows.append({"seed": int(seed_dir.name[4:]), "best_val_return": best_val,
                     "best_at_update": int(best["update"]), "updates": int(curve[-1]["update"]),
                     "minutes": round(curve[-1]["elapsed_s"] / 60, 1), "path": policy})
    if not rows:
        raise SystemExit(f"no finished run under {runs}")
    pick = max(rows, key=lambda r: r["best_val_return"])
    mix = {k: v for k, v in MIXES[name].items()}
    path = write_shipped(name, pick["path"], {
        "mix": mix, "picked_seed": pick["seed"], "picked_by": "validation return (annotation-free)",
        "seeds": [{k: v for k, v in r.items() if k != "path"} for r in rows]})
    print(f"shipped {name}: seed {pick['seed']} (validation return {pick['best_val_return']:+.3f}) → "
          f"{path.relative_to(POLICY_DIR.parents[2])}")
    return path


def main() -> None:
    """Train the requested seeds (in parallel processes) and ship the best."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("name", choices=sorted(MIXES))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--jobs", type=int, default=2, help="seeds trained at once (one core each)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "policies")
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--ship-only", action="store_true")
    ap.add_argument("--init", type=Path, default=None, help="fine-tune this policy.pt instead of the mix's")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # a worker: train this seed only
    a = ap.parse_args()
    runs = a.out / a.name
    if a.one is not None:
        train_one(a.name, a.one, runs / f"seed{a.one}", a.data, a.init)
        return
    if not a.ship_only:
        pending = list(a.seeds)
        procs: list[subprocess.Popen[bytes]] = []
        while pending or procs:
            while pending and len(procs) < a.jobs:
                s = pending.pop(0)
                cmd = [sys.executable, __file__, a.name, "--one", str(s), "--out", str(a.out)]
                for flag, value in (("--data", a.data), ("--init", a.init)):
                    if value is not None:
                        cmd += [flag, str(value)]
                procs.append(subprocess.Popen(cmd))
            time.sleep(2)
            for p in [p for p in procs if p.poll() is not None]:
                procs.remove(p)
                if p.returncode:
                    raise SystemExit(f"a training run failed ({p.args})")
    ship(a.name, runs)


if __name__ == "__main__":
    main()
