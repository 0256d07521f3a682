"""OpenSim scaling and inverse kinematics of one person's markers (Pose2Sim's model and setups).

Scaling: the frames where the person stands straightest and is seen whole (:func:`static_frames`) give each
measurement of the scaling setup (thigh: ``LHip``–``LKnee`` and ``RHip``–``RKnee``, …) its length — the median
over those frames, left and right averaged — and the measurement's bodies are scaled by that length over the same
distance on the unscaled model (OpenSim's ``manualScale``, run by its ``ScaleTool``; the markers stay where the
marker set puts them). One change to the setup (``width=True``, the default of ``polypose kinematics``; off with
``--no-torso-width``): the torso's width (its z axis) is scaled by the shoulder width (``LShoulder``–``RShoulder``,
:data:`WIDTH_MEASUREMENTS`), its height and depth by the setup's torso measurement. The setup's one factor for the
whole torso left the demo's person 0 with shoulders 12.7% (4.5 cm) too wide, 2.9 cm of IK error at the left one.

Inverse kinematics: OpenSim's ``InverseKinematicsSolver`` frame by frame, each marker weighted by its IK task's
weight times its weight in that frame (1 measured, :data:`~polypose.kinematics.markers.INTERPOLATED_WEIGHT`
interpolated; missing markers are left out of the frame), the setup's coordinate tasks kept. Returns the joint
angles (degrees; translations in metres) and each marker's error per frame.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import PolyposeError
from .markers import MarkerTrack

FloatArray = NDArray[np.float64]
STATIC_FRAMES = 10  # frames the scaling measures lengths over
DEFAULT_MASS_KG = 70.0
# A rotation the markers hardly constrain (subtalar, wrist deviation, hip rotation) can flip between two poses that
# fit the markers equally well from one frame to the next (38.9° in one step on the demo, as with Pose2Sim's IK).
# A weak temporal term holds every free rotation near its previous value (this weight per rad² of change; the marker
# tasks weigh 0.05-2 per m²).
SMOOTHING_WEIGHT = 7e-5
# Body → (axis, marker pair): that axis of the body is scaled by the pair's length (the other axes keep the
# setup's measurement). The torso's z axis points to the right.
WIDTH_MEASUREMENTS: dict[str, tuple[int, tuple[str, str]]] = {"torso": (2, ("LShoulder", "RShoulder"))}
Scale = tuple[float, float, float]  # a body's scale factors along its x, y, z axes


def opensim_module() -> Any:
    """``import opensim``, or one clear error saying how to install it."""
    try:
        import opensim
    except ImportError as exc:
        raise PolyposeError(f"OpenSim is not installed ({exc})",
                            fix="pip install 'polypose[kinematics]' (or: pip install opensim==4.6)") from None
    opensim.Logger.removeFileSink()  # else it writes opensim.log into the working folder
    opensim.Logger.setLevelString("warn")
    return opensim


# --- static frames ---------------------------------------------------------------------------------------------
def _angle(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """The angle at b of a–b–c, degrees, per frame."""
    u, v = a - b, c - b
    cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def straightness(track: MarkerTrack) -> FloatArray:
    """Per frame, how far the person is from standing straight (degrees; NaN where a needed marker is missing).

    The sum over both sides of the knee flexion (180° − hip–knee–ankle) and the hip flexion (180° −
    shoulder–hip–knee), plus the trunk's tilt from vertical (hips' midpoint → shoulders' midpoint against y up).
    """
    m = {n: track.points[:, i] for i, n in enumerate(track.names)}
    need = ("LShoulder", "RShoulder", "LHip", "RHip", "LKnee", "RKnee", "LAnkle", "RAnkle")
    if any(n not in m for n in need):
        return np.full(len(track.frames), np.nan)
    bend = np.zeros(len(track.frames))
    for s in "LR":
        bend += 180.0 - _angle(m[f"{s}Hip"], m[f"{s}Knee"], m[f"{s}Ankle"])
        bend += 180.0 - _angle(m[f"{s}Shoulder"], m[f"{s}Hip"], m[f"{s}Knee"])
    trunk = (m["LShoulder"] + m["RShoulder"]) / 2 - (m["LHip"] + m["RHip"]) / 2
    tilt = np.degrees(np.arccos(np.clip(trunk[:, 1] / np.linalg.norm(trunk, axis=-1), -1.0, 1.0)))
    return bend + tilt


def static_frames(track: MarkerTrack, n: int = STATIC_FRAMES) -> NDArray[np.int64]:
    """Indices (into ``track``) of the ``n`` frames where the person stands straightest and is seen whole.

    Seen whole: every marker measured (not interpolated); when fewer than ``n`` frames are, the frames with the
    most measured markers are used.
    """
    score = straightness(track)
    measured = (track.weight >= 1.0).sum(axis=1)
    if not np.isfinite(score).any():
        raise PolyposeError("no frame shows the shoulders, hips, knees and ankles together: the person cannot be "
                            "scaled", fix="choose a person seen whole in some frames (--person)")
    full = measured == len(track.names)
    pool = np.flatnonzero(full & np.isfinite(score))
    if len(pool) < n:
        order = np.lexsort((np.nan_to_num(score, nan=np.inf), -measured))
        pool = order[np.isfinite(score[order])][:max(n, len(pool))]
    return np.sort(pool[np.argsort(score[pool], kind="stable")][:n]).astype(np.int64)


# --- scaling -----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Measurement:
    """A scaling measurement: the marker pairs whose length scales the bodies."""

    name: str
    pairs: tuple[tuple[str, str], ...]
    bodies: tuple[str, ...]


def measurements(scaling_setup: Path) -> list[Measurement]:
    """The applied measurements of a ScaleTool setup file."""
    out = []
    for m in ET.parse(scaling_setup).getroot().iter("Measurement"):
        if (m.findtext("apply") or "").strip().lower() != "true":
            continue
        pairs = tuple((a, b) for a, b in (p.text.split() for p in m.iter("markers") if p.text))
        bodies = tuple(b.get("name", "") for b in m.iter("BodyScale"))
        out.append(Measurement(m.get("name", ""), pairs, bodies))
    return out


def pair_lengths(track: MarkerTrack, frames: NDArray[np.int64], pairs: list[tuple[str, str]]) -> FloatArray:
    """Median length (m) of each marker pair over ``frames`` (NaN where a marker is missing)."""
    idx = {n: i for i, n in enumerate(track.names)}
    out = np.full(len(pairs), np.nan)
    for k, (a, b) in enumerate(pairs):
        if a in idx and b in idx:
            d = np.linalg.norm(track.points[frames, idx[a]] - track.points[frames, idx[b]], axis=-1)
            if np.isfinite(d).any():
                out[k] = float(np.nanmedian(d))
    return out


def model_marker_distances(osim: Any, model_file: Path, pairs: list[tuple[str, str]]) -> FloatArray:
    """Distance (m) of each marker pair on a model in its default pose (NaN where the model lacks a marker)."""
    model = osim.Model(str(model_file))
    state = model.initSystem()
    markers = model.getMarkerSet()
    names = {markers.get(i).getName() for i in range(markers.getSize())}

    def at(n: str) -> FloatArray:
        return np.array(markers.get(n).getLocationInGround(state).to_numpy(), dtype=float)

    return np.array([np.linalg.norm(at(a) - at(b)) if a in names and b in names else np.nan for a, b in pairs])


def scale_factors(track: MarkerTrack, frames: NDArray[np.int64], setup: list[Measurement],
                  model_distances: dict[tuple[str, str], float], width: bool = False) -> dict[str, Scale]:
    """Body → scale factors (x, y, z).

    Per measurement, the mean over its pairs of (measured length / model length), on every axis of its bodies; then,
    with ``width``, each body of :data:`WIDTH_MEASUREMENTS` has that axis set by its pair's ratio (where both markers
    are seen). ``model_distances`` must hold every pair of ``setup`` (and of :data:`WIDTH_MEASUREMENTS`).
    """
    out: dict[str, Scale] = {}
    for m in setup:
        measured = pair_lengths(track, frames, list(m.pairs))
        model = np.array([model_distances.get(p, np.nan) for p in m.pairs])
        ratio = measured / model
        if not np.isfinite(ratio).any():
            continue  # nothing measures it: the body keeps its size
        f = float(np.nanmean(ratio))
        for body in m.bodies:
            out[body] = (f, f, f)
    for body, (axis, pair) in WIDTH_MEASUREMENTS.items() if width else ():
        ratio = pair_lengths(track, frames, [pair])[0] / model_distances.get(pair, np.nan)
        if body in out and np.isfinite(ratio):
            axes = list(out[body])
            axes[axis] = float(ratio)
            out[body] = (axes[0], axes[1], axes[2])
    return out


def scaling_pairs(setup: list[Measurement]) -> list[tuple[str, str]]:
    """Every marker pair the scaling measures: the setup's and :data:`WIDTH_MEASUREMENTS`'."""
    return sorted({p for m in setup for p in m.pairs} | {pair for _, pair in WIDTH_MEASUREMENTS.values()})


def model_with_markers(osim: Any, model_file: Path, markers_file: Path, out: Path) -> Path:
    """The unscaled model with the marker set attached, written to ``out`` (what scaling starts from)."""
    model = osim.Model(str(model_file))
    model.set_MarkerSet(osim.MarkerSet(str(markers_file)))
    model.initSystem()
    model.printToXML(str(out))
    return out


def scale_model(osim: Any, with_markers: Path, scaling_setup: Path, factors: dict[str, Scale], out_model: Path,
                mass_kg: float = DEFAULT_MASS_KG) -> Path:
    """``with_markers`` (:func:`model_with_markers`) scaled by ``factors`` (OpenSim's ScaleTool, manual only)."""
    tree = ET.parse(scaling_setup)
    root = tree.getroot()
    tool = root.find("ScaleTool")
    assert tool is not None, f"{scaling_setup} has no ScaleTool"
    tool.set("name", out_model.stem)  # the scaled model's name (one per person)
    _set(tool, "mass", f"{mass_kg:g}")
    _set(tool.find("GenericModelMaker"), "model_file", str(with_markers))
    scaler = tool.find("ModelScaler")
    _set(scaler, "scaling_order", "manualScale")
    for m in tool.iter("Measurement"):
        _set(m, "apply", "false")
    scale_set = tool.find(".//ScaleSet/objects")
    assert scale_set is not None
    for s in list(scale_set):
        scale_set.remove(s)
    for body, f in sorted(factors.items()):
        s = ET.SubElement(scale_set, "Scale")
        ET.SubElement(s, "scales").text = " ".join(f"{x:.6f}" for x in f)
        ET.SubElement(s, "segment").text = body
        ET.SubElement(s, "apply").text = "true"
    for mf in tool.iter("marker_file"):
        mf.text = "Unassigned"
    _set(scaler, "output_model_file", str(out_model))
    _set(tool.find("MarkerPlacer"), "apply", "false")
    setup_file = out_model.with_name(out_model.stem + "_scaling_setup.xml")
    tree.write(setup_file, encoding="unicode", xml_declaration=True)
    out_model.unlink(missing_ok=True)
    osim.ScaleTool(str(setup_file)).run()  # its return value is False without a marker placement step
    if not out_model.is_file():
        raise PolyposeError("OpenSim's ScaleTool failed", setup_file, "see OpenSim's messages above")
    setup_file.unlink()
    return out_model


def _set(parent: ET.Element | None, tag: str, text: str) -> None:
    assert parent is not None
    el = parent.find(tag)
    if el is None:
        el = ET.SubElement(parent, tag)
    el.text = text


# --- inverse kinematics ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IKResult:
    """Joint angles over the frames, and how far the model's markers stayed from the measured ones."""

    times: FloatArray  # (T,) s
    frames: NDArray[np.int64]  # (T,)
    coordinates: tuple[str, ...]
    values: FloatArray  # (T, C): degrees for rotations, metres for translations
    rotational: NDArray[np.bool_]  # (C,)
    markers: tuple[str, ...]
    marker_error_m: FloatArray  # (T, M): NaN where the marker was left out of the frame

    @property
    def rms_m(self) -> FloatArray:
        """(T,) RMS marker error per frame over the markers used."""
        return np.sqrt(np.nanmean(self.marker_error_m ** 2, axis=1))

    @property
    def max_m(self) -> FloatArray:
        """(T,) largest marker error per frame."""
        return np.nanmax(self.marker_error_m, axis=1)


def ik_tasks(ik_setup: Path) -> tuple[dict[str, float], list[tuple[str, float, float]]]:
    """The IK setup's marker weights (applied tasks) and its coordinate tasks (name, weight, value)."""
    markers: dict[str, float] = {}
    coords: list[tuple[str, float, float]] = []
    root = ET.parse(ik_setup).getroot()
    for task in root.iter("IKMarkerTask"):
        if (task.findtext("apply") or "true").strip().lower() == "true":
            markers[task.get("name", "")] = float(task.findtext("weight") or 1.0)
    for task in root.iter("IKCoordinateTask"):
        if (task.findtext("apply") or "true").strip().lower() == "true":
            coords.append((task.get("name", ""), float(task.findtext("weight") or 1.0),
                           float(task.findtext("value") or 0.0)))
    return markers, coords


def inverse_kinematics(osim: Any, model_file: Path, trc: Path, track: MarkerTrack, ik_setup: Path,
                       accuracy: float = 1e-5, smoothing: float = SMOOTHING_WEIGHT) -> IKResult:
    """Joint angles of ``track`` (written as ``trc``) on the scaled model, frame by frame.

    ``smoothing``: the weight of a coordinate task holding each free rotation near its value in the previous frame
    (per rad²; 0: none, OpenSim's IK tool as Pose2Sim runs it).
    """
    model = osim.Model(str(model_file))
    state = model.initSystem()
    weights, coord_tasks = ik_tasks(ik_setup)
    used = [n for n in track.names if n in weights]
    weight_set = osim.SetMarkerWeights()
    for n in used:
        weight_set.cloneAndAppend(osim.MarkerWeight(n, weights[n]))
    table = osim.TimeSeriesTableVec3(str(trc))
    refs = osim.MarkersReference(table, weight_set)
    coord_refs = osim.SimTKArrayCoordinateReference()
    coord_set = model.getCoordinateSet()
    for name, w, value in coord_tasks:
        if coord_set.contains(name):
            ref = osim.CoordinateReference(name, osim.Constant(value))
            ref.setWeight(w)
            coord_refs.push_back(ref)
    coords = [coord_set.get(i) for i in range(coord_set.getSize())]
    rotational = np.array([c.getMotionType() == 1 for c in coords])
    tasked = {name for name, _, _ in coord_tasks}
    # the temporal term: every free rotation pulled weakly towards its value in the previous frame
    held = [c.getName() for c, r in zip(coords, rotational, strict=True)
            if r and not c.getLocked(state) and c.getName() not in tasked] if smoothing > 0 else []
    for name in held:
        ref = osim.CoordinateReference(name, osim.Constant(0.0))
        ref.setWeight(0.0)  # no pull towards the default pose in the first frame
        coord_refs.push_back(ref)
    solver = osim.InverseKinematicsSolver(model, refs, coord_refs, math.inf)
    solver.setAccuracy(accuracy)
    col = {n: i for i, n in enumerate(track.names)}
    T = len(track.frames)
    values = np.full((T, len(coords)), np.nan)
    errors = np.full((T, len(used)), np.nan)
    state.setTime(float(track.times[0]))
    solver.assemble(state)  # the first frame with the tasks' weights (the weights can change once assembled)
    last: tuple[float, ...] | None = None
    for k in range(T):
        state.setTime(float(track.times[k]))
        goal = tuple(weights[n] * float(track.weight[k, col[n]]) for n in used)
        if goal != last:  # new weights: the assembler starts again from the previous frame's pose
            for n, wn in zip(used, goal, strict=True):
                solver.updateMarkerWeight(n, wn)
            solver.assemble(state)
            last = goal
        else:
            solver.track(state)
        values[k] = [c.getValue(state) for c in coords]
        for name in held:  # the next frame's temporal term: each free rotation's value in this one
            solver.updateCoordinateReference(name, coord_set.get(name).getValue(state), smoothing)
        for i in range(solver.getNumMarkersInUse()):
            name = solver.getMarkerNameForIndex(i)
            if name in used and track.weight[k, col[name]] > 0:
                errors[k, used.index(name)] = solver.computeCurrentMarkerError(name)
    values[:, rotational] = np.degrees(values[:, rotational])
    return IKResult(track.times, track.frames, tuple(c.getName() for c in coords), values, rotational, tuple(used),
                    errors)


def write_mot(osim: Any, result: IKResult, path: Path) -> Path:
    """The joint angles as an OpenSim motion file (``inDegrees=yes``), readable by ``TimeSeriesTable``."""
    table = osim.TimeSeriesTable()
    table.setColumnLabels(list(result.coordinates))
    for t, row in zip(result.times, result.values, strict=True):
        table.appendRow(float(t), osim.RowVector(row.tolist()))
    table.addTableMetaDataString("inDegrees", "yes")
    table.addTableMetaDataString("name", path.stem)
    osim.STOFileAdapter.write(table, str(path))
    return path
