"""Joint angles from a reconstruction: OpenSim scaling and inverse kinematics per person (after Pose2Sim).

:func:`person_kinematics` runs one person: markers (:mod:`.markers`), static frames, scaling and IK
(:mod:`.solve`) with Pose2Sim's model and setup files (:mod:`.setup`), and writes ``<stem>_p<id>.mot``,
``<stem>_p<id>.osim``, the markers' ``<stem>_p<id>_markers.trc`` and ``<stem>_p<id>_ik_errors.csv``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import PolyposeError
from ..io.export import write_trc
from ..reconstruction import Reconstruction
from .markers import as_reconstruction, marker_track
from .setup import MODELS, model_path, skeleton_setup
from .solve import (
    DEFAULT_MASS_KG,
    SMOOTHING_WEIGHT,
    IKResult,
    Scale,
    inverse_kinematics,
    measurements,
    model_marker_distances,
    model_with_markers,
    opensim_module,
    pair_lengths,
    scale_factors,
    scale_model,
    scaling_pairs,
    static_frames,
    write_mot,
)

__all__ = ["KinematicsOptions", "PersonKinematics", "person_kinematics", "run_kinematics"]


@dataclass(frozen=True)
class KinematicsOptions:
    """How the model is made and solved.

    Which model, the temporal term's weight, the body mass, and whether the torso's width is scaled by the shoulders
    (:data:`~.solve.WIDTH_MEASUREMENTS`; False: by the torso's height, as Pose2Sim's setup does).
    """

    model: str = "simple"
    smoothing: float = SMOOTHING_WEIGHT
    mass_kg: float = DEFAULT_MASS_KG
    torso_width: bool = True

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise PolyposeError(f"unknown model {self.model!r}", fix=f"--model must be one of: {', '.join(MODELS)}")
        if not (math.isfinite(self.smoothing) and 0.0 <= self.smoothing <= 1.0):
            raise PolyposeError(f"--smoothing {self.smoothing} is out of range",
                                fix=f"give a weight from 0 (none) to 1; the default is {SMOOTHING_WEIGHT:g}")
        if not (math.isfinite(self.mass_kg) and 5.0 <= self.mass_kg <= 300.0):
            raise PolyposeError(f"--mass-kg {self.mass_kg} is out of range", fix="give the person's mass, 5-300 kg")


@dataclass(frozen=True)
class PersonKinematics:
    """What :func:`person_kinematics` wrote and measured for one person."""

    person: int
    mot: Path
    osim: Path
    trc: Path
    errors_csv: Path
    static_frames: list[int]  # frame numbers
    scale: dict[str, Scale]  # body → factors along its x, y, z
    segments: list[tuple[str, str, float, float]]  # (marker a, marker b, reconstruction m, scaled model m)
    ik: IKResult
    options: KinematicsOptions

    def summary(self) -> dict[str, Any]:
        """The JSON the CLI prints for this person."""
        rms = self.ik.rms_m
        return {"mot": str(self.mot), "osim": str(self.osim), "frames": len(self.ik.frames),
                "marker_rms_m_median": float(np.nanmedian(rms)), "marker_rms_m_p95": float(np.nanpercentile(rms, 95)),
                "static_frames": self.static_frames, "markers_trc": str(self.trc),
                "ik_errors_csv": str(self.errors_csv)}


def person_kinematics(recon: Reconstruction, person: int, out: Path, stem: str,
                      options: KinematicsOptions | None = None) -> PersonKinematics:
    """Scale the model to person ``person`` of ``recon`` and run IK over their frames; the files go to ``out``."""
    opts = options or KinematicsOptions()
    osim = opensim_module()
    setup = skeleton_setup(recon.skeleton.name)
    slot = _slot(recon, person)
    unscaled = model_path(opts.model)
    osim.ModelVisualizer.addDirToGeometrySearchPaths(str(unscaled.parent / "Geometry"))
    names = _marker_names(osim, setup.markers)
    track = marker_track(recon, slot, names)
    if len(track.frames) < 2:
        raise PolyposeError(f"person {person} is seen in {len(track.frames)} frame(s): too few for kinematics")
    _make_folder(out)
    base = out.resolve() / f"{stem}_p{person}"  # absolute: OpenSim reads a setup's paths from the setup's folder
    trc = write_trc(as_reconstruction(recon, slot, track), base.with_name(base.name + "_markers.trc"))[0]
    static = static_frames(track)
    scaling = measurements(setup.scaling)
    pairs = scaling_pairs(scaling)
    with_markers = model_with_markers(osim, unscaled, setup.markers, base.with_name(base.name + "_unscaled.osim"))
    generic = dict(zip(pairs, model_marker_distances(osim, with_markers, pairs).tolist(), strict=True))
    factors = scale_factors(track, static, scaling, generic, width=opts.torso_width)
    osim_file = scale_model(osim, with_markers, setup.scaling, factors, base.with_suffix(".osim"), opts.mass_kg)
    with_markers.unlink()
    measured = pair_lengths(track, static, pairs)
    scaled = model_marker_distances(osim, osim_file, pairs)
    segments = [(a, b, float(m), float(s)) for (a, b), m, s in zip(pairs, measured, scaled, strict=True)]
    ik = inverse_kinematics(osim, osim_file, trc, track, setup.ik, smoothing=opts.smoothing)
    mot = write_mot(osim, ik, base.with_suffix(".mot"))
    errors_csv = _write_errors(ik, base.with_name(base.name + "_ik_errors.csv"))
    return PersonKinematics(person, mot, osim_file, trc, errors_csv, [int(track.frames[i]) for i in static], factors,
                            segments, ik, opts)


def _slot(recon: Reconstruction, person: int) -> int:
    hits = np.flatnonzero(recon.person_ids == person)
    if hits.size == 0:
        raise PolyposeError(f"no person with id {person}", fix=f"choose one of {recon.person_ids.tolist()}")
    return int(hits[0])


def _make_folder(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PolyposeError(f"cannot create the output folder ({exc.strerror or exc})", out,
                            "choose another --out") from None


def _marker_names(osim: object, markers_file: Path) -> list[str]:
    ms = osim.MarkerSet(str(markers_file))  # type: ignore[attr-defined]
    return [ms.get(i).getName() for i in range(ms.getSize())]


def _write_errors(ik: IKResult, path: Path) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame", "time_s", "rms_m", "max_m", *ik.markers])
        for k in range(len(ik.frames)):
            row = ik.marker_error_m[k]
            w.writerow([int(ik.frames[k]), f"{ik.times[k]:.6f}", f"{ik.rms_m[k]:.6f}", f"{ik.max_m[k]:.6f}",
                        *("" if not np.isfinite(v) else f"{v:.6f}" for v in row)])
    return path


def run_kinematics(recon: Reconstruction, out: Path, stem: str, person: int | None = None,
                   options: KinematicsOptions | None = None, progress: Callable[[str], None] | None = None
                   ) -> list[PersonKinematics]:
    """:func:`person_kinematics` for ``person`` or everybody.

    A person who cannot be scaled is skipped (and said so), unless they were asked for by id: then the error stands.
    """
    opts = options or KinematicsOptions()
    skeleton_setup(recon.skeleton.name)  # the inputs are checked before anything is written
    if person is not None:
        _slot(recon, person)
    _make_folder(out)
    people = [int(p) for p in recon.person_ids] if person is None else [person]
    out_list = []
    for p in people:
        if progress is not None:
            progress(f"person {p}: scaling the model and solving the joint angles …")
        try:
            out_list.append(person_kinematics(recon, p, out, stem, opts))
        except PolyposeError as exc:
            if person is not None:
                raise
            if progress is not None:
                progress(f"person {p} skipped: {exc}")
    if not out_list:
        raise PolyposeError("no person could be scaled", fix="see the reasons above")
    return out_list
