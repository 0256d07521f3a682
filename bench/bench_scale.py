"""Scale-out benchmark: Ray on this machine, 1 and 2 workers, for detection and for ACTOR's episode collection.

    python bench/bench_scale.py --out bench/RESULTS_scale.md

1. Detection: ``polypose batch --steps detect`` on the Pose2Sim two-person session (4 cameras, the first 40
   frames; the detection cache emptied before every run): in-process, Ray with 1 worker, Ray with 2 workers.
2. Episode collection: 16 training episodes of the Panoptic dome with the sampling policy: in-process, 1 and 2 Ray
   actors.
3. Overheads: an empty Ray task's round trip, an actor call's, and the bytes one task moves (weights out, one
   episode's rollout back; a detection task returns a summary and writes to the shared session folder).
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import pickle
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from polypose.active.data import training_source
from polypose.active.distributed import Job, LocalCollector, RayCollector
from polypose.active.policy import PolicyNet, Precision
from polypose.batch import BatchOptions, run_batch
from polypose.datasets import find_data_dir
from polypose.datasets.pose2sim_demo import demo_dir


def _session(tmp: Path) -> Path:
    src = demo_dir("Demo_MultiPerson")
    root = tmp / "session"
    if root.exists():
        shutil.rmtree(root)
    (root / "videos").mkdir(parents=True)
    for v in sorted((src / "videos").glob("*.mp4")):
        os.symlink(v, root / "videos" / v.name)
    shutil.copy(src / "calibration.toml", root / "calibration.toml")
    return root


def measure_detection(workers: int) -> dict[str, float]:
    """One run in this (fresh) process: 0 workers = in-process, else Ray with that many."""
    with tempfile.TemporaryDirectory() as tmp:
        root = _session(Path(tmp))
        kw: dict[str, object] = {"use_ray": False} if workers == 0 else {"workers": workers}
        t0 = time.perf_counter()
        res = run_batch([root], BatchOptions(steps=("detect",), frames="0:40", **kw))  # type: ignore[arg-type]
        wall = time.perf_counter() - t0
    if res[0].status == "failed":
        raise RuntimeError(res[0].error)
    return {"wall_s": wall}


def measure_collection(workers: int) -> dict[str, float]:
    """16 training episodes in this (fresh) process: 0 = in-process collector, else that many Ray actors."""
    torch.set_num_threads(1)
    data = find_data_dir(required=True)
    assert data is not None
    factory = functools.partial(training_source, str(data), "panoptic")
    net = PolicyNet()
    jobs = [Job(0, 0, k, 16) for k in range(16)]
    prec = Precision.annealed(0.0)
    t0 = time.perf_counter()
    col = LocalCollector(factory) if workers == 0 else RayCollector(factory, workers)
    col.collect(net, jobs[:max(workers, 1)], prec, 10)  # workers up, scenes loaded, code warm
    start = time.perf_counter() - t0
    t0 = time.perf_counter()
    rollouts = col.collect(net, jobs, prec, 10)
    out = {"wall_s": time.perf_counter() - t0, "start_s": start,
           "rollout_bytes": float(statistics.median(len(pickle.dumps(r)) for r in rollouts)),
           "weights_bytes": float(len(pickle.dumps({k: v.clone() for k, v in net.state_dict().items()})))}
    if workers:
        out.update(_overheads())
    col.close()
    return out


def _run(kind: str, workers: int) -> dict[str, float]:
    r = subprocess.run([sys.executable, __file__, "--measure", kind, str(workers)], capture_output=True, text=True,
                       timeout=900, env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return dict(json.loads(r.stdout.strip().splitlines()[-1]))


def detection() -> list[str]:
    rows = ["| layout | wall s (4 cameras x 40 frames, Ray start-up included) | speed-up vs in-process | "
            "vs 1 Ray worker |", "|---|---|---|---|"]
    walls = {n: _run("detect", n)["wall_s"] for n in (0, 1, 2)}
    for n, label in ((0, "in-process (no Ray)"), (1, "Ray, 1 worker"), (2, "Ray, 2 workers")):
        rows.append(f"| {label} | {walls[n]:.1f} | {walls[0] / walls[n]:.2f}x | {walls[1] / walls[n]:.2f}x |")
    return rows


def collection() -> tuple[list[str], dict[str, float]]:
    res = {n: _run("collect", n) for n in (0, 1, 2)}
    rows = ["| layout | wall s (16 episodes) | speed-up vs in-process | vs 1 actor | start s (scenes loaded) |",
            "|---|---|---|---|---|"]
    for n, label in ((0, "in-process"), (1, "Ray, 1 actor"), (2, "Ray, 2 actors")):
        w = res[n]["wall_s"]
        rows.append(f"| {label} | {w:.2f} | {res[0]['wall_s'] / w:.2f}x | {res[1]['wall_s'] / w:.2f}x | "
                    f"{res[n]['start_s']:.1f} |")
    return rows, res[1]


def _noop() -> int:
    return 0


class _Echo:
    def ping(self) -> int:
        return 0


def _overheads() -> dict[str, float]:
    import ray

    f = ray.remote(num_cpus=0)(_noop)  # the actors hold every CPU: a 1-CPU task would wait for ever
    ray.get(f.remote())
    t0 = time.perf_counter()
    for _ in range(50):
        ray.get(f.remote())
    task_ms = (time.perf_counter() - t0) / 50 * 1e3
    a = ray.remote(num_cpus=0)(_Echo).remote()
    ray.get(a.ping.remote())
    t0 = time.perf_counter()
    for _ in range(50):
        ray.get(a.ping.remote())
    actor_ms = (time.perf_counter() - t0) / 50 * 1e3
    ray.kill(a)
    return {"task_ms": task_ms, "actor_call_ms": actor_ms}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("bench/RESULTS_scale.md"))
    ap.add_argument("--measure", nargs=2, metavar=("KIND", "WORKERS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    logging.getLogger("ray").setLevel(logging.ERROR)
    if args.measure:  # one measurement per fresh process: no Ray state carried between them
        kind, n = args.measure[0], int(args.measure[1])
        print(json.dumps(measure_detection(n) if kind == "detect" else measure_collection(n)))
        return
    det = detection()
    print("\n".join(det), flush=True)
    col, sizes = collection()
    lines = ["# Scale-out benchmark (Ray)", "",
             f"`python bench/bench_scale.py` — {platform.machine()}, {os.cpu_count()} cores, Ray on this machine "
             "(`ray.init(num_cpus=N)`), every run in a fresh process.", "",
             "## Detection (`polypose batch --steps detect`, a task per camera)", "",
             *det, "", "## ACTOR episode collection (Ray actors, the learner recomputes the log-probabilities)", "",
             *col, "", "## Overheads and data moved per task", "",
             f"- Empty Ray task round trip: {sizes['task_ms']:.2f} ms; actor method call: "
             f"{sizes['actor_call_ms']:.2f} ms (mean of 50).",
             f"- Collection: the weights sent per update {sizes['weights_bytes'] / 1e3:.0f} kB (once, through the "
             f"object store, shared by the actors); one episode's rollout back {sizes['rollout_bytes'] / 1e6:.2f} MB "
             "(every step's state: heatmaps, camera history, auxiliary values).",
             "- Detection: a task returns a summary of a few hundred bytes and writes its chunks into the session's "
             "detection cache; on a cluster that folder must be shared storage, and each camera's video is read "
             "where its task runs.", ""]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
