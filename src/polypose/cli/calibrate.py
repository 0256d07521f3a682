"""``polypose calibrate``: a session's cameras calibrated from its people."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ..io.calibration import read_calibration

if TYPE_CHECKING:
    pass
from .common import app, camera_progress, console, print_warnings


@app.command()
def calibrate(
    session_dir: Annotated[Path, typer.Argument(help="session folder (videos/)")],
    intrinsics: Annotated[Path | None, typer.Option(help="calibration whose intrinsics to use (default: the "
                                                         "session's; its extrinsics are ignored)")] = None,
    focal_px: Annotated[float | None, typer.Option(help="intrinsics unknown: this focal length (px) for every "
                                                        "camera, principal point at the centre, no distortion")]
    = None,
    fov_deg: Annotated[float | None, typer.Option(help="intrinsics unknown: the focal length that spans this field "
                                                       "of view across the long side (default when the session "
                                                       "has no calibration: 65)")] = None,
    refine_focal: Annotated[bool | None, typer.Option("--refine-focal/--no-refine-focal",
                                                      help="refine each camera's focal length in the bundle "
                                                           "adjustment (default: only when the intrinsics are "
                                                           "not given)")] = None,
    person_height: Annotated[float, typer.Option(help="stature prior for the metric scale, m")] = 1.70,
    people: Annotated[int | None, typer.Option(min=1, help="how many people to match across views (default: the "
                                                           "most any camera tracks at once)")] = None,
    out: Annotated[Path | None, typer.Option(help="output TOML (default: <session>/calibration_from_people.toml)")]
    = None,
    workers: Annotated[int, typer.Option(help="cameras detected in parallel processes")] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="print the camera errors as JSON")] = False,
) -> None:
    """Calibrate the cameras' extrinsics from the people they see (intrinsics known, or a default to refine)."""
    from ..calibrate.from_people import SelfCalibrationOptions
    from ..calibrate.session import calibrate_session, calibration_summary, calibration_warnings, starting_intrinsics
    from ..geometry.bundle import BundleAdjustOptions
    from ..io.calibration import write_toml_calibration
    from ..io.video import open_session
    from ..viz.calibration_report import write_calibration_report

    session = open_session([session_dir])
    if intrinsics is not None and (focal_px is not None or fov_deg is not None):
        raise typer.BadParameter("give either --intrinsics or --focal-px/--fov-deg, not both")
    rig, guessed = starting_intrinsics(session, intrinsics, focal_px, fov_deg)
    warnings = session.size_mismatches(rig) if not guessed else []
    refine = guessed if refine_focal is None else refine_focal
    options = SelfCalibrationOptions(person_height_m=person_height, n_people=people,
                                     bundle=BundleAdjustOptions(refine_focal=refine))
    with camera_progress(session.camera_names, quiet=False) as progress:
        cal, dets = calibrate_session(session, rig, options, workers=workers, progress=progress)
    path = out or session.root / "calibration_from_people.toml"
    write_toml_calibration(cal.rig, path)
    ref = read_calibration(session.calibration) if session.calibration is not None else None
    report = write_calibration_report(cal, dets, path.with_name(path.stem + "_report.html"),
                                      ref.subset(cal.rig.names) if ref is not None else None,
                                      title=f"calibration of {session.root.name} from its people")
    doc: dict[str, Any] = {"calibration": str(path), "report": str(report), **calibration_summary(cal, ref),
                           "intrinsics": "guessed" if guessed else str(intrinsics or session.calibration)}
    if warnings:
        doc["warnings"] = warnings
    print_warnings([*warnings, *calibration_warnings(cal)])  # on stderr: with --json, stdout holds the JSON only
    if as_json:
        print(json.dumps(doc))
        return
    if guessed:
        start = ", ".join(f"{c.name} {c.K[0, 0]:.0f}" for c in rig)
        console.print(f"intrinsics not given: assumed principal points at the image centres, no distortion, focal "
                      f"lengths {start} px{' (then refined)' if refine else ''}; pass --intrinsics for better")
    console.print(f"{cal.status.name}: {len(cal.rig)} cameras → {path} (report: {report})")
    if refine:
        console.print("  focal lengths: " + ", ".join(f"{n} {f:.0f} px" for n, f in doc["focal_px"].items()))
    for name, e in doc["cameras"].items():
        console.print(f"  {name}: {e['rotation_error_deg']:.2f}° and {e['center_error_m'] * 100:.1f} cm from "
                      f"{session.calibration.name if session.calibration else ''} (after one similarity)")
