"""Your own cameras: lenses from a board, offsets from the people, the reconstruction from bare videos.

    make bench-sync-board
    (= .venv/bin/python bench/bench_sync_board.py --out bench/RESULTS_calibrate.md: replaces the file's section
       that starts at MARKER (bench/sections.py); bench_calibrate.py keeps it when it rewrites the rest)

1. **Board**: the Pose2Sim single-person demo's checkerboard images (4x7 inner corners, 60 mm, 7 per camera)
   → each lens (:func:`polypose.calibrate.session.board_intrinsics`) against the Qualisys file.
2. **Sync**: the two-person demo's videos trimmed at the start (cam01 12 frames, cam02 19, cam03 9, cam04 0: the
   same moment then appears -7, +3 and +12 frames later than in cam01) and re-encoded by OpenCV (mp4v), once at
   60 fps and once with cam03 at 30 fps; the untouched demo (offsets 0); Shelf's OpenPose files shifted by
   dropping leading frames (offsets +7, -12, 0, +10), without and with the calibration for the coarse search.
3. **Sync → reconstruction**: `polypose reconstruct --no-recover` of the trimmed session with the estimated
   offsets, against the same videos re-encoded untrimmed, and against the trimmed session with the true offsets.
4. **Bare videos**: `polypose reconstruct DIR --calibration auto` on the demo's videos alone (lenses guessed, or
   from the board), against the reconstruction with the Qualisys file: people, and the median joint distance
   after one similarity (:func:`polypose.metrics.reconstruction_agreement`).

Needs the Pose2Sim demo (fetched from PyPI on first use) and ../shared/data (Shelf). About 10 minutes here.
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
from dataclasses import replace
from pathlib import Path

import numpy as np

from sections import publish  # bench/sections.py (the script's folder is on sys.path)

MARKER = "<!-- bench_sync_board.py -->"
TRIM = {"cam01": 12, "cam02": 19, "cam03": 9, "cam04": 0}
SHELF_TRIM = [10, 3, 22, 10, 0]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    out = subprocess.run([sys.executable, "-m", "polypose.cli", *args], capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"polypose {' '.join(args)} failed:\n{out.stderr[-2000:]}")
    return out


def board_rows() -> list[str]:
    from polypose.calibrate.board import Board
    from polypose.calibrate.session import board_intrinsics
    from polypose.datasets.pose2sim_demo import demo_dir
    from polypose.io.boards import default_board_folder
    from polypose.io.calibration import read_calibration

    demo = demo_dir("Demo_SinglePerson")
    qualisys = read_calibration(demo / "calibration.toml")
    t0 = time.perf_counter()
    rig, lenses = board_intrinsics(default_board_folder(demo), qualisys.names, Board.parse("checkerboard:4x7:60mm"))
    seconds = time.perf_counter() - t0
    rows = []
    for cam in qualisys:
        lens, K = lenses[cam.name], rig[cam.name].K
        rows.append(f"| {cam.name} | {lens.views_found} / {lens.views_used} / {len(lens.rejected)} | "
                    f"{lens.median_error_px:.2f} | {lens.coverage * 100:.0f}% | {K[0, 0]:.1f} | {cam.K[0, 0]:.1f} | "
                    f"{(K[0, 0] / cam.K[0, 0] - 1) * 100:+.2f}% | ({K[0, 2]:.1f}, {K[1, 2]:.1f}) | "
                    f"({cam.K[0, 2]:.1f}, {cam.K[1, 2]:.1f}) | "
                    f"{K[0, 2] - cam.K[0, 2]:+.1f}, {K[1, 2] - cam.K[1, 2]:+.1f} |")
    rows.append(f"\n{len(qualisys)} cameras in {seconds:.1f} s.")
    return rows


def _sync_row(label: str, root: Path, truth: dict[str, float]) -> tuple[str, dict[str, float]]:
    import json

    _cli("detect", str(root), "--workers", "2")  # detection cached first: the sync's own time is what is timed
    t0 = time.perf_counter()
    doc = json.loads(_cli("sync", str(root), "--json").stdout)
    seconds = time.perf_counter() - t0
    got = doc["offsets_frames"]
    cells = " / ".join(f"{got[c]:+.2f} ({truth[c]:+g})" for c in truth if c != doc["reference"])
    errors = [abs(got[c] - truth[c]) for c in truth if c != doc["reference"]]
    return f"| {label} | {cells} | {max(errors):.2f} | {seconds:.1f} |", got


def shelf_rows() -> list[str]:
    from polypose.datasets import find_data_dir
    from polypose.datasets.shelf import (
        IMAGE_SIZE,
        candidates_to_detections,
        read_shelf_calibration,
        read_shelf_candidates,
    )
    from polypose.sync import estimate_sync

    root = find_data_dir(required=True)
    assert root is not None
    rig = read_shelf_calibration(root / "shelf" / "calibration_metres.json")
    cands = [read_shelf_candidates(root / "shelf" / "detections" / f"{c}.txt", IMAGE_SIZE, first_frame=300)
             for c in range(5)]
    dets = candidates_to_detections(cands, rig.names)
    truth = [SHELF_TRIM[0] - t for t in SHELF_TRIM]
    kp = [dets.keypoints[c, SHELF_TRIM[c]:] for c in range(5)]
    conf = [dets.confidence[c, SHELF_TRIM[c]:] for c in range(5)]
    rows = []
    for label, calibrated in (("Shelf, OpenPose files shifted (no calibration)", False),
                              ("Shelf, the same, the calibration scoring the coarse search", True)):
        t0 = time.perf_counter()
        sync = estimate_sync(list(rig.names), kp, conf, [None] * 5, [25.0] * 5, rig=rig if calibrated else None)
        seconds = time.perf_counter() - t0
        cells = " / ".join(f"{c.offset_frames:+.2f} ({t:+d})" for c, t in zip(sync.cameras[1:], truth[1:],
                                                                                strict=True))
        err = max(abs(c.offset_frames - t) for c, t in zip(sync.cameras[1:], truth[1:], strict=True))
        rows.append(f"| {label} | {cells} | {err:.2f} | {seconds:.1f} |")
    return rows


def _median_mm(a_path: Path, b_path: Path, frame_shift: int = 0) -> tuple[float, int, int]:
    """Median distance (mm) of the people's joints, paired by the Hungarian method, in the same world."""
    from polypose.io.reconstruction import read_reconstruction
    from polypose.metrics import reconstruction_agreement

    a, b = read_reconstruction(a_path), read_reconstruction(b_path)
    b = replace(b, frames=b.frames + frame_shift)
    agree = reconstruction_agreement(a, b)
    _, ia, ib = np.intersect1d(a.frames, b.frames, return_indices=True)
    ids_a, ids_b = list(a.person_ids), list(b.person_ids)
    d = np.concatenate([np.linalg.norm(a.points_3d[ia][:, ids_a.index(p)] - b.points_3d[ib][:, ids_b.index(q)],
                                       axis=-1).ravel() for p, q in agree.matched.items()])
    return float(np.nanmedian(d) * 1000), agree.people_a, agree.people_b


def sync_rows(work: Path) -> tuple[list[str], list[str]]:
    from polypose.datasets.pose2sim_demo import demo_dir
    from polypose.io.sync import read_sync, write_sync
    from polypose.testing import trimmed_session

    demo = demo_dir("Demo_MultiPerson")
    truth60 = {c: float(TRIM["cam01"] - t) for c, t in TRIM.items()}
    truth30 = {c: v * (0.5 if c == "cam03" else 1.0) for c, v in truth60.items()}
    rows = []
    t60 = trimmed_session(demo, work / "trimmed60", TRIM)
    rows.append(_sync_row("demo trimmed, 60 fps", t60, truth60)[0])
    t30 = trimmed_session(demo, work / "trimmed30", TRIM, ("cam03",))
    rows.append(_sync_row("demo trimmed, cam03 at 30 fps (its own frames)", t30, truth30)[0])
    plain = trimmed_session(demo, work / "plain", dict.fromkeys(TRIM, 0))
    rows.append(_sync_row("demo as filmed, re-encoded (offsets 0)", plain, dict.fromkeys(TRIM, 0.0))[0])
    rows += shelf_rows()
    # the reconstruction: estimated offsets vs true offsets vs the untrimmed videos (same codec)
    exact = work / "trimmed60_true"
    shutil.copytree(t60, exact)
    sync = read_sync(exact / "sync.toml")
    write_sync(replace(sync, cameras=tuple(replace(c, offset_s=truth60[c.name] / 60) for c in sync.cameras)),
               exact / "sync.toml")
    (plain / "sync.toml").unlink()  # the untrimmed videos, reconstructed as filmed
    for root in (t60, exact, plain):
        _cli("reconstruct", str(root), "--no-recover", "--no-report")
    rec = "reconstruction/reconstruction.json"
    est_plain = _median_mm(plain / rec, t60 / rec, TRIM["cam01"])
    true_plain = _median_mm(plain / rec, exact / rec, TRIM["cam01"])
    est_true = _median_mm(exact / rec, t60 / rec)
    recon = [f"| estimated offsets vs the untrimmed videos | {est_plain[0]:.1f} | {est_plain[1]} / {est_plain[2]} |",
             f"| true offsets vs the untrimmed videos (the codec's share) | {true_plain[0]:.1f} | "
             f"{true_plain[1]} / {true_plain[2]} |",
             f"| estimated vs true offsets (the estimate's share) | {est_true[0]:.1f} | {est_true[1]} / "
             f"{est_true[2]} |"]
    return rows, recon


def bare_rows(work: Path) -> list[str]:
    from polypose.datasets.pose2sim_demo import demo_dir
    from polypose.io.reconstruction import read_reconstruction
    from polypose.metrics import reconstruction_agreement

    demo = demo_dir("Demo_MultiPerson")
    board = demo_dir("Demo_SinglePerson") / "calibration" / "intrinsics"
    root = work / "bare"
    (root / "videos").mkdir(parents=True)
    for cam in TRIM:
        os.symlink(demo / "videos" / f"{cam}.mp4", root / "videos" / f"{cam}.mp4")
    shutil.copy(demo / "calibration.toml", root / "calibration.toml")
    _cli("reconstruct", str(root), "--no-report", "--workers", "2", "--out", str(root / "true"))
    (root / "calibration.toml").unlink()
    rows = []
    for label, extra in (("lenses guessed (65°), focal lengths refined", []),
                         ("lenses from the checkerboard images", ["--board", "checkerboard:4x7:60mm",
                                                                  "--board-images", str(board)])):
        name = "board" if extra else "guessed"
        t0 = time.perf_counter()
        out = _cli("reconstruct", str(root), "--calibration", "auto", "--no-report", "--out", str(root / name),
                   *extra)
        seconds = time.perf_counter() - t0
        summary = next(line for line in out.stdout.splitlines() if "people over" in line)
        agree = reconstruction_agreement(read_reconstruction(root / "true" / "reconstruction.json"),
                                         read_reconstruction(root / name / "reconstruction.json"))
        rows.append(f"| {label} | {summary.split(';')[0]} | {agree.identity_agreement:.3f} | "
                    f"{agree.median_joint_mm:.1f} | {agree.scale:.3f} | {seconds:.0f} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="RESULTS_calibrate.md: its section (from MARKER to the "
                                                           "next marker) is replaced")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        board = board_rows()
        sync, recon = sync_rows(work)
        bare = bare_rows(work)
    lines = [MARKER, "", "## Your own cameras: lenses from a board, offsets from the people, bare videos", "",
             f"`make bench-sync-board` (bench/bench_sync_board.py) — {platform.machine()}, {os.cpu_count()} cores.",
             "", "### Lenses from the Pose2Sim demo's checkerboard images (4x7 inner corners, 60 mm)", "",
             "| camera | images: board found / used / left out | median px | image covered | focal px | Qualisys "
             "focal px | focal vs Qualisys | principal point | Qualisys principal point | difference px |",
             "|---|---|---|---|---|---|---|---|---|---|", *board, "",
             "### Offsets from the people (`polypose sync SESSION --json`; estimate (truth), frames)", "",
             "| session | cam02 / cam03 / cam04 (Shelf: cameras 1-4) | worst error, frames | seconds |",
             "|---|---|---|---|", *sync, "",
             "### The reconstruction of the synchronised session (`polypose reconstruct --no-recover`)", "",
             "| comparison | median joint distance mm | people |", "|---|---|---|", *recon, "",
             "### Bare videos (`polypose reconstruct DIR --calibration auto`) against the Qualisys rig's "
             "reconstruction", "",
             "| lenses | result | identity agreement | median joint mm after one similarity | scale | seconds |",
             "|---|---|---|---|---|---|", *bare, ""]
    publish("\n".join(lines), MARKER, args.out)


if __name__ == "__main__":
    main()
