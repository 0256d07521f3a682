"""Load benchmark: peak memory of `polypose reconstruct` against the length of a 4-camera session.

    python bench/bench_load.py --out bench/RESULTS_load.md [--frames 1000,3000,10000,30000]

For each length a simulated session is written (`polypose sim --rig ring4 --people 2`, 25 frames/s: one
OpenPose JSON file per camera and frame, as OpenPose or our own detector export them), then reconstructed in a
fresh process, twice:

- **streamed** — `polypose reconstruct SESSION`: the detections are read 500 frames at a time
  (``OpenPoseStream``); only the result grows with the session;
- **in memory** — the same pipeline handed every frame at once (``read_sim_session`` → one ``Detections2D``),
  what `polypose reconstruct` did before, for reference.

Peak memory is the child process's maximum resident set (``wait4``), which includes the interpreter and the
libraries (the first row of the table: an empty run that imports them).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

POLYPOSE = [sys.executable, "-m", "polypose.cli"]

IN_MEMORY = """
import sys
from polypose.sim.session import read_sim_session
from polypose.reconstruct import reconstruct_detections
dets, rig, _, meta = read_sim_session(sys.argv[1])
recon = reconstruct_detections(dets, rig, float(meta["fps"]))
print(recon.points_3d.shape)
"""

IMPORTS = "import polypose.cli, polypose.reconstruct, polypose.sim.session"


def _peak(cmd: list[str]) -> tuple[float, float]:
    """(peak resident MB, wall s) of one child process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if status != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.read().decode()[-2000:] if proc.stderr else ''}")
    return usage.ru_maxrss / 1024, wall  # Linux: kB


def _size_mb(folder: Path) -> float:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file()) / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--frames", default="1000,3000,10000,30000")
    args = ap.parse_args()
    lengths = [int(v) for v in args.frames.split(",")]
    base, _ = _peak([sys.executable, "-c", IMPORTS])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for T in lengths:
            session = Path(tmp) / f"sim{T}"
            subprocess.run([*POLYPOSE, "sim", "--out", str(session), "--rig", "ring4", "--people", "2",
                            "--duration", str(T / 25), "--fps", "25", "--no-debug"], check=True,
                           stdout=subprocess.DEVNULL)
            det_mb = _size_mb(session / "detections")
            streamed, wall_s = _peak([*POLYPOSE, "reconstruct", str(session), "--no-report"])
            result_mb = _size_mb(session / "reconstruction")
            in_memory, wall_m = _peak([sys.executable, "-c", IN_MEMORY, str(session)])
            rows.append((T, det_mb, streamed, wall_s, in_memory, wall_m, result_mb))
            print(f"{T} frames: streamed {streamed:.0f} MB in {wall_s:.0f} s, in memory {in_memory:.0f} MB "
                  f"in {wall_m:.0f} s", flush=True)
            shutil.rmtree(session)
    (T0, _, s0, _, m0, _, _), (T1, _, s1, _, m1, _, _) = rows[0], rows[-1]
    lines = ["# Load benchmark: peak memory against session length", "",
             f"`python bench/bench_load.py` — {platform.machine()}, {os.cpu_count()} cores; simulated ring of 4 "
             "cameras, 2 people (and the simulated detector's false positives), 25 frames/s.", "",
             f"Interpreter + libraries alone: {base:.0f} MB.", "",
             "| frames | detection files MB | streamed: peak MB | s | in memory: peak MB | s | result files MB |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {T} | {d:.0f} | {s:.0f} | {ws:.0f} | {m:.0f} | {wm:.0f} | {r:.1f} |"
              for T, d, s, ws, m, wm, r in rows]
    if len(rows) > 1:
        lines += ["", f"Growth from {T0} to {T1} frames: streamed {(s1 - s0) / (T1 - T0) * 1000:.1f} MB per 1000 "
                  f"frames, in memory {(m1 - m0) / (T1 - T0) * 1000:.1f} MB per 1000 frames. The streamed run "
                  "holds one 500-frame chunk of detections and the result: per frame and track 25 joints x "
                  "(xyz, confidence, status, error, views), and the tracker's spurious short tracks count too."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
