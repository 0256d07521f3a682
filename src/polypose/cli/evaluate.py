"""Simulated sessions and the benchmarks with ground truth: ``polypose sim``, ``polypose eval ...``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from ..errors import PolyposeError

if TYPE_CHECKING:
    pass
from .common import app, console, shelf_frames


@app.command()
def sim(
    out: Annotated[Path, typer.Option(help="session folder to write")],
    rig: Annotated[str, typer.Option(help="panoptic, panoptic-vga, panoptic-all, shelf, campus, pose2sim, dome<N>, "
                                          "ring<N>, drone<N>")] = "shelf",
    people: Annotated[int, typer.Option(help="number of people, 1-8")] = 3,
    duration: Annotated[float, typer.Option(help="seconds")] = 4.0,
    fps: Annotated[float, typer.Option(help="frames per second")] = 25.0,
    seed: Annotated[int, typer.Option(help="random seed (the same seed gives the same session)")] = 0,
    interaction: Annotated[bool, typer.Option(help="people in facing pairs at conversational distance")] = False,
    skeleton: Annotated[str, typer.Option(help="joint set of the detections: BODY25 or COCO17")] = "BODY25",
    model: Annotated[str, typer.Option(help="detector model: a shipped name or a JSON file")] = "openpose_shelf",
    clips: Annotated[list[Path] | None, typer.Option(help="mocap files (.bvh / .amc); default: the data folder's")
                     ] = None,
    debug: Annotated[bool, typer.Option(help="write debug pictures of the middle frame")] = True,
) -> None:
    """Write a simulated session: mocap people in a rig, detections from a fitted detector model, ground truth."""
    from ..datasets import find_data_dir
    from ..sim import SceneOptions, load_clip, named_rig, shipped_model, simulate
    from ..sim.detector import DetectorModel
    from ..sim.scene import default_clip_paths
    from ..sim.session import write_sim_session
    from ..skeleton import get_skeleton

    skel = get_skeleton(skeleton)
    if skel.name not in ("BODY25", "COCO17"):
        raise ValueError(f"--skeleton must be BODY25 or COCO17 (the OpenPose JSON layouts), got {skeleton!r}")
    paths = clips or default_clip_paths(find_data_dir(required=True) or Path("."))
    detector = DetectorModel.from_json(model) if model.endswith(".json") else shipped_model(model)
    result = simulate(named_rig(rig), [load_clip(p) for p in paths],
                      SceneOptions(n_people=people, duration_s=duration, fps=fps, seed=seed, interaction=interaction),
                      detector, skel)
    folder = write_sim_session(result, out, debug_images=debug)
    vis = result.detections.visibility
    seen = float((vis == 0).sum() / max((vis != 5).sum(), 1))
    console.print(f"{result.scene.n_frames} frames, {people} people ({', '.join(result.scene.clips)}), "
                  f"{len(result.rig.rig)} cameras of {rig}; {seen * 100:.0f}% of joints visible → {folder}")


eval_app = typer.Typer(no_args_is_help=True, help="Benchmarks with ground truth.")


app.add_typer(eval_app, name="eval")


@eval_app.command("shelf")
def eval_shelf(
    data: Annotated[Path | None, typer.Option(help="folder holding shelf/ (default: ../shared/data)")] = None,
    gt: Annotated[Path | None, typer.Option(help="ground truth file (default: shelf/gt_frames_300_449.txt)")] = None,
    frames: Annotated[str, typer.Option(help="Shelf frames a:b, half-open, within the detections' 300-600; scored "
                                             "against the ground truth inside its 300-449 (or --gt, whose first "
                                             "frame is a)")] = "300:450",
    calibration: Annotated[str | None, typer.Option(help="a calibration file of the 5 cameras (default: "
                                                         "shelf/calibration_metres.json), or auto: calibrated from "
                                                         "the people and compared with the file's rig")] = None,
    calibration_frames: Annotated[str | None, typer.Option(help="with --calibration auto: the detection frames a:b "
                                                                "to calibrate from (default: --frames)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
) -> None:
    """The calibrated pipeline on the Shelf OpenPose detections: PCP per actor, MPJPE, identity switches, fps.

    With --calibration auto also the agreement with the file's rig's reconstruction of the same frames, which needs
    no ground truth: any frames of 300-600 (e.g. --frames 450:600).
    """
    from ..datasets import find_data_dir
    from ..datasets.shelf import evaluate_shelf

    first, stop = shelf_frames(frames)
    if calibration_frames is not None and calibration != "auto":
        raise ValueError("--calibration-frames is for --calibration auto (the frames it calibrates from)")
    root = data if data is not None else find_data_dir(required=True)
    assert root is not None
    calib_rng = shelf_frames(calibration_frames, "--calibration-frames") if calibration_frames is not None else None
    result = evaluate_shelf(root, gt, (first, stop),
                            calibration if calibration in (None, "auto") else Path(calibration),
                            calibration_frames=calib_rng)
    if as_json:
        print(json.dumps(result))
        return
    p = result["pcp"]
    if p is not None:
        table = Table(title=f"Shelf frames {first}-{stop - 1}: PCP (%)")
        for col in ("actor 1", "actor 2", "actor 3", "average", "MPJPE mm", "identity switches", "fps"):
            table.add_column(col, justify="right")
        table.add_row(*(f"{p[k]:.1f}" if p[k] is not None else "absent"
                        for k in ("actor1", "actor2", "actor3", "average")),
                      f"{result['mpjpe_mm']:.1f}", str(result["identity_switches"]), f"{result['fps']:.0f}")
        console.print(table)
    else:
        console.print(f"Shelf frames {first}-{stop - 1}: no ground truth for these frames (not scored)")
    if "agreement" in result:
        a = result["agreement"]
        worst = max(result["cameras"].values(), key=lambda c: c["rotation_error_deg"], default=None)
        console.print(f"calibration from the people: {result['calibration_status']}"
                      + (f", cameras within {worst['rotation_error_deg']:.2f}° / "
                         f"{max(c['center_error_m'] for c in result['cameras'].values()) * 100:.1f} cm of the "
                         "file's rig" if worst else ""))
        console.print(f"its reconstruction against the file's rig's: joints {a['median_joint_mm']:.1f} mm apart "
                      f"(median, after one similarity), {a['identity_agreement'] * 100:.1f}% of the people's frames "
                      f"with the same person, {a['identity_switches']} extra identity "
                      f"switch{'' if a['identity_switches'] == 1 else 'es'}, people per frame "
                      f"{a['people_per_frame_auto']:.2f} (from the people) vs {a['people_per_frame_true']:.2f} (file)")


@eval_app.command("sim")
def eval_sim(
    session: Annotated[Path, typer.Argument(help="folder written by polypose sim")],
    as_json: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
) -> None:
    """The calibrated pipeline on a simulated session's detections, scored against its ground truth."""
    from ..reconstruct import reconstruct_detections
    from ..sim.evaluate import evaluate_against_truth
    from ..sim.session import read_sim_session

    dets, rig, truth, meta = read_sim_session(session)
    result = evaluate_against_truth(reconstruct_detections(dets, rig, float(meta["fps"])), truth)  # type: ignore[arg-type]
    if as_json:
        print(json.dumps(result))
        return
    console.print(f"{session}: PCP {result['pcp']['average']:.1f}% ({result['pcp']}), MPJPE "
                  f"{result['mpjpe_mm']:.1f} mm, {result['identity_switches']} identity switches, "
                  f"{result['people_per_frame']} people per frame over {result['frames']} frames")


@eval_app.command("edit")
def eval_edit(
    camera: Annotated[str, typer.Option(help="the camera whose monocular reconstruction is edited")] = "cam01",
    user: Annotated[str, typer.Option(help="the scripted user's abilities: 2d (image clicks), 2d+order (also which "
                                           "joint is in front), 2d+side (also a side-view depth, --depth-noise-cm)")]
    = "2d+order",
    views: Annotated[str | None, typer.Option(help="clicks in these calibrated cameras, the edited one first "
                                                   "(e.g. cam01,cam03)")] = None,
    depth_noise_cm: Annotated[float, typer.Option(help="2d+side: the user's depth error (Gaussian, cm)")] = 5.0,
    projection: Annotated[str, typer.Option(help="pinhole (the camera's intrinsics) or weak (iPose's weak "
                                                 "perspective)")] = "pinhole",
    keyframe_every: Annotated[int, typer.Option(help="frames between keyframes (propagation spans them)")] = 10,
    drags: Annotated[int, typer.Option(help="drags per keyframe at most")] = 15,
    snap: Annotated[bool, typer.Option(help="snap each dragged part to the person mask")] = True,
    propagate: Annotated[bool, typer.Option(help="propagate each keyframe to the frames up to the next")] = True,
    tracker: Annotated[str, typer.Option(help="propagation's point tracker: detections (the frames' own, shifted by "
                                              "the correction) or lk (Lucas-Kanade)")] = "detections",
    carry: Annotated[bool, typer.Option(help="propagation carries the correction (off: the paper's smoothness of "
                                             "the pose itself)")] = True,
    seed: Annotated[int, typer.Option(help="the scripted user's noise")] = 0,
    work: Annotated[Path, typer.Option(help="folder for the edit log")] = Path("out/eval_edit"),
    as_json: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
) -> None:
    """The editing engine's scripted user on the Pose2Sim single-person demo (reference: the 4-camera rig).

    MPJPE (pelvis-aligned, cam01's frame) before and after the edits, over all frames, the keyframes and the frames
    propagation touched; the reference's metric depth is never used by 2d and 2d+order.
    """
    from ..edit.propagate import PropagateOptions
    from ..edit.scripted_user import USERS, ScriptedUserOptions, pose2sim_scripted_user

    if user not in USERS:
        raise PolyposeError(f"--user {user!r} is not a scripted user", fix=f"choose one of {', '.join(USERS)}")
    view_names = tuple(v.strip() for v in views.split(",")) if views else None
    if view_names is not None and (len(view_names) < 2 or view_names[0] != camera):
        raise PolyposeError(f"--views {views!r} must name two or more cameras, {camera} first",
                            fix=f"e.g. --views {camera},cam03")
    opts = ScriptedUserOptions(keyframe_every=keyframe_every, drags_per_keyframe=drags, snap=snap, propagate=propagate,
                               user=user, depth_noise_cm=depth_noise_cm, seed=seed)
    report = pose2sim_scripted_user(work, camera, opts, projection, PropagateOptions(carry=carry), tracker,
                                    views=view_names).as_json()
    if as_json:
        print(json.dumps(report))
        return
    console.print(f"{camera} ({projection}, user {user}, views {','.join(report['views'])}): MPJPE "
                  f"{report['mpjpe_before_mm']} → {report['mpjpe_after_mm']} mm (keyframes "
                  f"{report['mpjpe_keyframes_before_mm']} → {report['mpjpe_keyframes_after_mm']}, propagated frames "
                  f"{report['mpjpe_propagated_frames_before_mm']} → {report['mpjpe_propagated_frames_after_mm']}), "
                  f"PA-MPJPE {report['pa_mpjpe_before_mm']} → {report['pa_mpjpe_after_mm']} mm, 2D "
                  f"{report['error_2d_before_px']} → {report['error_2d_after_px']} px; "
                  f"{report['edits_per_100_frames']} keyframes and {report['drags_per_100_frames']} drags per 100 "
                  f"frames, {report['refused_frames']} propagated frame(s) refused"
                  + "".join(f"; {report[k]} ms per {what}" for k, what in (
                      ("ms_per_drag", "drag"), ("ms_per_snap", "snap"), ("ms_per_propagation", "propagation"))
                      if report[k] == report[k]))  # NaN: the user made no such operation
