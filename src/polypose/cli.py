"""``polypose`` command line: thin commands over library functions.

Errors caused by the input (``PolyposeError``) print one line naming the file and the fix, exit code 2.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from . import __version__
from .errors import MissingInputError, PolyposeError
from .geometry import TriangulationOptions, triangulate_rig
from .io.calibration import FORMATS, read_calibration
from .io.detections import read_openpose_cameras
from .io.results import write_points

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="3D poses of every person in a scene, from cameras.")
console = Console(width=130)


@app.command()
def version() -> None:
    """Print the polypose version."""
    print(__version__)


@app.command()
def info(
    calibration: Annotated[Path, typer.Argument(help="calibration (.toml, .qca.txt, Panoptic/Shelf/VoxelPose .json)")],
    fmt: Annotated[str | None, typer.Option("--format", help=f"one of {', '.join(FORMATS)}; default: detect")] = None,
    plot: Annotated[Path | None, typer.Option(help="save a top-down plot of the rig to this PNG")] = None,
) -> None:
    """Print the cameras of a calibration: resolution, focal length, centre, viewing direction."""
    rig = read_calibration(calibration, fmt)
    table = Table(title=f"{calibration.name}: {len(rig)} cameras (world z up, metres)")
    for col in ("camera", "size px", "fx px", "fy px", "centre x y z m", "looks along", "distortion"):
        table.add_column(col)
    for cam in rig:
        c, d = cam.center_world, cam.optical_axis_world
        table.add_row(cam.name, f"{cam.image_size[0]}x{cam.image_size[1]}", f"{cam.K[0, 0]:.1f}", f"{cam.K[1, 1]:.1f}",
                      f"{c[0]:+.2f} {c[1]:+.2f} {c[2]:+.2f}", f"{d[0]:+.2f} {d[1]:+.2f} {d[2]:+.2f}",
                      "yes" if cam.has_distortion else "no")
    console.print(table)
    if plot is not None:
        from .viz.rig import plot_rig_top_down

        plot_rig_top_down(rig, plot, title=calibration.name)
        console.print(f"top-down plot written to {plot}")


@app.command()
def triangulate(
    detections: Annotated[Path, typer.Argument(help="folder with one OpenPose-JSON subfolder per camera")],
    calibration: Annotated[Path, typer.Option(help="calibration file of the same cameras")],
    out: Annotated[Path, typer.Option(help="output .json or .npz with the 3D points per frame")],
    method: Annotated[str, typer.Option(help="dlt, robust or pairwise")] = "robust",
    min_views: Annotated[int, typer.Option(help="fewest views per joint")] = 2,
    max_reproj_error_px: Annotated[float, typer.Option(help="robust: drop views reprojecting farther")] = 15.0,
) -> None:
    """Triangulate one person seen by calibrated cameras (the most confident person of each image)."""
    rig = read_calibration(calibration)
    folders = _camera_folders(detections, rig.names)
    dets = read_openpose_cameras(folders, rig.names)
    best = np.argmax(dets.confidence.sum(-1), axis=-1)  # (C, T): most confident person per image
    kp = np.take_along_axis(dets.keypoints, best[..., None, None, None], axis=2)[:, :, 0]
    conf = np.take_along_axis(dets.confidence, best[..., None, None], axis=2)[:, :, 0]
    opts = TriangulationOptions(method=method, min_views=min_views, max_reproj_error_px=max_reproj_error_px)  # type: ignore[arg-type]
    res = triangulate_rig(rig, kp, conf, opts)
    write_points(out, dets.frames, dets.skeleton, res)
    ok = res.ok
    console.print(f"{len(dets.frames)} frames, {ok.mean() * 100:.1f}% of joints triangulated, median reprojection "
                  f"error {np.nanmedian(res.reproj_error_px):.2f} px → {out}")


def _camera_folders(root: Path, names: list[str]) -> list[Path]:
    """The subfolder of ``root`` whose name contains each camera name (e.g. ``cam01_json`` for ``cam01``)."""
    if not root.is_dir():
        raise MissingInputError("detections folder not found", root, "pass a folder with one subfolder per camera")
    subdirs = sorted(p for p in root.iterdir() if p.is_dir())
    folders = []
    for name in names:
        hits = [p for p in subdirs if name in p.name]
        if len(hits) != 1:
            found = [p.name for p in subdirs]
            raise MissingInputError(f"{len(hits)} subfolders match camera {name!r} (found {found})", root,
                                    "name each camera's folder after it, e.g. cam01_json")
        folders.append(hits[0])
    return folders


def main() -> None:
    """Entry point: run the app, turning user errors into one line and exit code 2."""
    try:
        app()
    except (PolyposeError, ValueError) as exc:  # ValueError: a bad option value met a library argument check
        print(f"polypose: error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
