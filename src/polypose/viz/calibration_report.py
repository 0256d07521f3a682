"""The report page of a calibration from the people.

Where the cameras are, how well they explain the joints, and what the calibration was made from (which people,
frames and camera pairs).

Self-contained HTML (plotly inlined), written next to the calibration by ``polypose calibrate``.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from ..calibrate.from_people import SelfCalibration, SelfCalibrationOptions
from ..camera import Rig
from ..detections import Detections2D
from ..geometry.similarity import Similarity, align_similarity
from ..io.atomic import atomic_write_bytes

MAX_CHAIN_DEG = SelfCalibrationOptions().max_chain_deg  # the default the calibration used
MAX_GAIN = SelfCalibrationOptions().max_other_pose_gain


def _residuals(cal: SelfCalibration) -> dict[int, np.ndarray]:
    """Camera index → reprojection errors (px) of the points it saw, after bundle adjustment."""
    if cal.bundle is None:
        return {}
    placed = np.nonzero(cal.placed)[0]
    X = cal.bundle.points_3d
    out = {}
    for i, c in enumerate(placed):
        x = cal.observations[c]
        ok = np.isfinite(x).all(-1) & np.isfinite(X).all(-1)
        cam = cal.bundle.rig[i]
        front = cam.world_to_cam(X[ok])[:, 2] > 0
        err = np.linalg.norm(cam.project(X[ok][front]) - x[ok][front], axis=-1)
        out[int(c)] = err
    return out


def _moved(rig: Rig, sim: Similarity) -> Rig:
    """The rig carried by ``X' = s R X + t`` (each camera sees the moved world as it saw the old one)."""
    from dataclasses import replace

    cams = []
    for cam in rig:
        R = cam.R_cam_from_world @ sim.R.T
        cams.append(replace(cam, R_cam_from_world=R, t_cam_from_world=-R @ sim.apply(cam.center_world)))
    return Rig(tuple(cams))


def _aligned_reference(cal: SelfCalibration, reference: Rig | None) -> Rig | None:
    """The reference rig moved onto the estimate by one similarity of the camera centres (for the layout plot)."""
    if reference is None or cal.placed.sum() < 3:
        return None
    ref = reference.subset(cal.rig.names)
    sel = np.nonzero(cal.placed)[0]
    return _moved(ref, align_similarity(ref.centers_world[sel], cal.rig.centers_world[sel]))


def figure_layout(cal: SelfCalibration, reference: Rig | None) -> go.Figure:
    """Cameras (centre + viewing direction) in the world frame, the people's joints, the reference if given."""
    fig = go.Figure()
    ref = _aligned_reference(cal, reference)
    if cal.bundle is not None:  # the people, in the calibrated world frame (same transform as the cameras)
        X = _points_in_world(cal)
        X = X[np.isfinite(X).all(-1)]
        if len(X) > 4000:
            X = X[np.random.default_rng(0).choice(len(X), 4000, replace=False)]
        fig.add_trace(go.Scatter3d(x=X[:, 0], y=X[:, 1], z=X[:, 2], mode="markers", name="people's joints",
                                   marker={"size": 1.5, "color": "#999"}))
    for rig, name, colour in ((cal.rig, "from the people", "#d62728"), (ref, "reference (aligned)", "#1f77b4")):
        if rig is None:
            continue
        C = rig.centers_world
        span = max(float(np.ptp(C, axis=0).max()), 1.0)
        for i, cam in enumerate(rig):
            if rig is cal.rig and not cal.placed[i]:
                continue
            d = cam.R_cam_from_world[2] * 0.15 * span
            fig.add_trace(go.Scatter3d(x=[C[i, 0], C[i, 0] + d[0]], y=[C[i, 1], C[i, 1] + d[1]],
                                       z=[C[i, 2], C[i, 2] + d[2]], mode="lines+markers+text",
                                       text=[cam.name, ""], line={"color": colour, "width": 4},
                                       marker={"size": [5, 1], "color": colour}, name=name,
                                       legendgroup=name, showlegend=i == 0))
    fig.update_layout(height=560, margin={"l": 0, "r": 0, "t": 30, "b": 0},
                      scene={"aspectmode": "data", "xaxis_title": "x m", "yaxis_title": "y m", "zaxis_title": "z m"})
    return fig


def _points_in_world(cal: SelfCalibration) -> np.ndarray:
    """The bundle's points in the calibrated (metric, z-up) world.

    The two frames differ by the similarity of the metric step; it is recovered exactly from the placed cameras'
    centres and axes (a unit along an axis before is ``scale_m`` after).
    """
    assert cal.bundle is not None
    sel = np.nonzero(cal.placed)[0]
    axis = cal.scale_m if np.isfinite(cal.scale_m) else 1.0  # (no scale: the rig kept the bundle's units)
    src = [p for cam in cal.bundle.rig for p in (cam.center_world, *(cam.center_world + cam.R_cam_from_world))]
    dst = [p for cam in (cal.rig[int(c)] for c in sel)
           for p in (cam.center_world, *(cam.center_world + axis * cam.R_cam_from_world))]
    return align_similarity(np.array(src), np.array(dst)).apply(cal.bundle.points_3d)


def figure_residuals(cal: SelfCalibration) -> go.Figure:
    """Per camera, the distribution of reprojection errors after bundle adjustment."""
    fig = go.Figure()
    for c, err in _residuals(cal).items():
        fig.add_trace(go.Box(y=np.minimum(err, 50.0), name=cal.rig[c].name, boxpoints=False))
    fig.update_layout(height=360, yaxis_title="reprojection error px (clipped at 50)", showlegend=False,
                      margin={"t": 20})
    return fig


def _table(head: list[str], rows: list[list[str]]) -> str:
    out = "<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"
    out += "".join("<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in r) + "</tr>" for r in rows)
    return out + "</table>"


def camera_rows(cal: SelfCalibration, reference: Rig | None) -> list[list[str]]:
    """One row per camera: placed, points seen, median / 90th percentile error, focal, gain, reference error.

    The gain is the other cameras' check (``SelfCalibration.other_pose_gain``); the errors are against
    ``reference``.
    """
    from ..metrics import placed_camera_errors

    res = _residuals(cal)
    err = None
    if reference is not None and cal.placed.sum() >= 3:
        err = placed_camera_errors(cal.rig, reference.subset(cal.rig.names), cal.placed)
    rows = []
    for c, cam in enumerate(cal.rig):
        r = res.get(c, np.zeros(0))
        seen = int(np.isfinite(cal.observations[c]).all(-1).sum()) if len(cal.observations) else 0
        row = [cam.name, "yes" if cal.placed[c] else "NO", str(seen),
               f"{np.median(r):.1f}" if len(r) else "-", f"{np.percentile(r, 90):.1f}" if len(r) else "-",
               f"{cam.K[0, 0]:.0f}"]
        gain = cal.other_pose_gain[c] if c < len(cal.other_pose_gain) else np.nan
        row.append(f"{gain:.2f}" if np.isfinite(gain) else "-")
        s_deg = cal.sigma_rotation_deg[c] if c < len(cal.sigma_rotation_deg) else np.nan
        s_m = cal.sigma_center_m[c] if c < len(cal.sigma_center_m) else np.nan
        row += [f"{s_deg:.2f}" if np.isfinite(s_deg) else "-", f"{s_m * 100:.1f}" if np.isfinite(s_m) else "-"]
        if err is not None:
            row += [f"{err.rotation_deg[c]:.2f}", f"{err.center_m[c] * 100:.1f}"] if cal.placed[c] else ["-", "-"]
        rows.append(row)
    return rows


def pair_rows(cal: SelfCalibration, max_chain_deg: float = MAX_CHAIN_DEG) -> list[list[str]]:
    """One row per camera pair: correspondences, essential-matrix inliers, median Sampson error, chain check, status.

    The chain check is the pair's rotation against the best chain through a third camera (self-validation, §3.2);
    when no pair passes it, none is set aside (the calibration uses them all) and the rows say so.
    """
    rows = []
    over = {k for k, rp in cal.pairs.items() if rp.ok and cal.chain_deg.get(k, np.nan) > max_chain_deg}
    none_passed = bool(over) and over == {k for k, rp in cal.pairs.items() if rp.ok}
    aside = " over the chain check's limit (no pair passed it: all used)" if none_passed else \
        " set aside by the chain check"
    for (a, b), rp in sorted(cal.pairs.items()):
        n = len(rp.inliers)
        rows.append([f"{cal.rig[a].name} – {cal.rig[b].name}", str(n), str(int(rp.inliers.sum())),
                     f"{100 * rp.inliers.mean():.0f}%" if n else "-",
                     f"{rp.median_sampson_px:.2f}" if np.isfinite(rp.median_sampson_px) else "-",
                     f"{chain:.2f}" if np.isfinite(chain := cal.chain_deg.get((a, b), np.nan)) else "-",
                     rp.status.name + (" (seed)" if cal.seed_pair == (a, b) else "")
                     + (aside if chain > max_chain_deg else "")])
    return rows


def people_rows(cal: SelfCalibration, dets: Detections2D) -> list[list[str]]:
    """One row per person cluster: its track in each camera and the frames it was seen in by two or more."""
    T, J = len(dets.frames), len(dets.skeleton)
    frames_of_point = np.unravel_index(cal.point_keys, (T, max(cal.n_people, 1), J)) if len(cal.point_keys) else None
    rows = []
    for person in range(cal.n_people):
        tracks = {c: tid for (c, tid), p in cal.person_of_track.items() if p == person}
        cells = []
        for c in range(len(cal.rig)):
            if c in tracks:
                n = int((dets.track_id[c] == tracks[c]).any(-1).sum())
                cells.append(f"track {tracks[c]} ({n} frames)")
            else:
                cells.append("-")
        if frames_of_point is not None:
            mine = frames_of_point[1] == person
            frames = np.unique(frames_of_point[0][mine])
            used = (f"{len(frames)} frames ({dets.frames[frames[0]]}–{dets.frames[frames[-1]]}), "
                    f"{int(mine.sum())} points") if len(frames) else "none"
        else:
            used = "none"
        rows.append([f"person {person}", *cells, used])
    return rows


def write_calibration_report(cal: SelfCalibration, dets: Detections2D, path: str | Path,
                             reference: Rig | None = None, title: str = "polypose calibration from the people",
                             warnings: list[str] | None = None) -> Path:
    """Write the HTML page; ``reference`` (another calibration of the same cameras) adds the error columns.

    ``warnings`` (what the command printed, e.g. :func:`~polypose.calibrate.session.calibration_warnings`) are
    listed at the top.
    """
    path = Path(path)
    figs = [figure_layout(cal, reference), figure_residuals(cal)]
    parts = [f.to_html(full_html=False, include_plotlyjs="inline" if i == 0 else False) for i, f in enumerate(figs)]
    ba = cal.bundle
    head = (f"status {cal.status.name}: {int(cal.placed.sum())} of {len(cal.rig)} cameras placed, "
            f"{cal.n_people} {'person' if cal.n_people == 1 else 'people'} matched across views, "
            f"{len(cal.point_keys)} joint points"
            + (f"; bundle adjustment: cost {ba.initial_cost:.4g} → {ba.final_cost:.4g} px² in {ba.n_evaluations} "
               f"evaluations" + ("" if ba.success else f" (not converged: {ba.message})") if ba is not None else "")
            + (f"; metric scale {cal.scale_m:.3f} m per unit (stature prior)" if np.isfinite(cal.scale_m)
               else "; scale unknown (no ankle-to-eye chain seen): units are the first camera pair's baseline")
            + ("; seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in cal.seconds.items()) if cal.seconds else ""))
    cam_head = ["camera", "placed", "points seen", "median error px", "90% error px", "focal px",
                "other cameras' pose gain", "could be off: σ rotation °", "σ centre cm"]
    if reference is not None and cal.placed.sum() >= 3:
        cam_head += ["rotation error °", "centre error cm"]
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:24px;max-width:1400px}} table{{border-collapse:collapse;margin:8px 0}}
td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}</style></head><body>
<h1>{html.escape(title)}</h1><p>{html.escape(head)}</p>
{"".join(f'<p class="warning" style="color:#a40">warning: {html.escape(w)}</p>' for w in warnings or [])}
<h2>Cameras</h2>{_table(cam_head, camera_rows(cal, reference))}
<p>Other cameras' pose gain: how many times more of the camera's observations a pose found on the joints the other
cameras triangulate explains than its own pose; over {MAX_GAIN:g} the camera disagrees with the others (status
INCONSISTENT). σ: how far the camera could be off, one standard deviation (jackknifes of the bundle adjustment over
time blocks and over joint definitions); 2σ beyond 2° or 10 cm makes the status UNCERTAIN (by default). Errors
against the reference are after one similarity alignment of the whole rig (camera centres).</p>
<h2>Layout</h2>{parts[0]}
<h2>Reprojection error after bundle adjustment</h2>{parts[1]}
<h2>Camera pairs (essential matrix from the matched joints)</h2>
{_table(["pair", "correspondences", "inliers", "inlier share", "median Sampson px", "chain check °", "status"],
        pair_rows(cal))}
<p>Chain check: the smallest angle between the pair's relative rotation and one chained through a third camera;
a pair no chain confirms within {MAX_CHAIN_DEG:g}° is not used to place cameras (by default).</p>
<h2>People used</h2>
{_table(["person", *cal.rig.names, "seen by two or more cameras"], people_rows(cal, dets))}
</body></html>"""
    return atomic_write_bytes(path, doc.encode())
