"""A 2D detector model: true projections → ``Detections2D`` that err like a real detector.

Every number of a ``DetectorModel`` is fitted to a real detector's errors (``polypose.sim.fit``; the shipped
models are in ``polypose/sim/data/``). Per camera and person:

1. the person is detected with a probability that grows with the fraction of its joints the camera sees
   (``person_detection_rate`` over bins of that fraction);
2. each joint goes missing with a probability by its ``Visibility`` (visible, occluded by another person,
   self-occluded), higher within ``border_margin`` of the image border; joints outside the image or behind the
   camera are never detected;
3. a detected joint moves in a uniformly random direction by a length drawn from the real error lengths of its
   joint type (left and right pooled; quantiles at ``ERROR_LEVELS``, in units of the person's image height). The
   real errors are not Gaussian — a joint-definition offset between detector and ground truth makes them
   Rice-like — so the model keeps their measured distribution instead of a sigma;
4. the arms, and separately the legs, swap left for right with ``arm_swap_rate`` / ``leg_swap_rate``;
5. confidences are drawn from the fitted quantiles of the real scores for the joint's visibility;
6. false positives: a Poisson number per image, each a copy of a person's 2D skeleton moved to a random place,
   with the fitted fraction of its joints and the false positives' score quantiles.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..camera import Rig
from ..conventions import FloatArray
from ..errors import FileFormatError
from ..io.atomic import atomic_write_bytes
from ..io.detections import Detections2D
from ..skeleton import Skeleton
from .occlusion import Visibility, joint_visibility

#: The joint type a joint without fitted errors borrows them from (side prefixes removed first).
FALLBACK_TYPE = {
    "nose": "head_bottom", "eye": "head_bottom", "ear": "head_bottom", "eye_inner": "head_bottom",
    "eye_outer": "head_bottom", "mouth": "head_bottom", "neck": "shoulder", "pelvis": "hip", "big_toe": "ankle",
    "small_toe": "ankle", "heel": "ankle", "foot_index": "ankle", "pinky": "wrist", "index": "wrist",
    "thumb": "wrist",
}
_ARM = ("shoulder", "elbow", "wrist", "pinky", "index", "thumb")
_LEG = ("hip", "knee", "ankle", "heel", "big_toe", "small_toe", "foot_index")
STATES = ("visible", "occluded", "self_occluded")


def joint_type(name: str) -> str:
    """``left_elbow`` → ``elbow``; central joints keep their name."""
    for side in ("left_", "right_"):
        if name.startswith(side):
            return name[len(side):]
    return name


#: Cumulative levels of ``JointError.length_quantiles``: every 5 %, and the tail at 98, 99, 99.5 and 100 %.
ERROR_LEVELS = (*np.round(np.arange(0.0, 0.951, 0.05), 2).tolist(), 0.98, 0.99, 0.995, 1.0)


@dataclass(frozen=True)
class JointError:
    """Position error of one joint type: quantiles (at ``ERROR_LEVELS``) of the error length in person heights."""

    length_quantiles: list[float]

    @property
    def median(self) -> float:
        """Median error length, person heights."""
        return float(np.interp(0.5, ERROR_LEVELS, self.length_quantiles))


@dataclass(frozen=True)
class DetectorModel:
    """Fitted behaviour of a 2D detector (see the module docstring for how each field is used).

    Attributes
    ----------
    name : str
    source : str
        What it was fitted to.
    joint_errors : dict joint type → JointError
    miss_rate : dict state (``STATES``) → probability a joint in that state is not detected
    border_margin : float
        Distance to the image border, in person heights, under which ``border_miss_rate`` applies instead.
    border_miss_rate : float
    person_detection_rate : list of float
        Probability the person is detected, for seen-joint fractions in ``person_bins`` (linear in between).
    person_bins : list of float
    arm_swap_rate, leg_swap_rate : float
    confidence_quantiles : dict state → 11 quantiles (0, 0.1, ..., 1) of the detected joints' scores
    false_positives_per_image : float
    false_positive_joint_fraction : float
    false_positive_confidence_quantiles : list of 11 float
    counts : dict
        How many samples each part was fitted on.
    """

    name: str
    source: str
    joint_errors: dict[str, JointError]
    miss_rate: dict[str, float]
    border_margin: float
    border_miss_rate: float
    person_detection_rate: list[float]
    person_bins: list[float]
    arm_swap_rate: float
    leg_swap_rate: float
    confidence_quantiles: dict[str, list[float]]
    false_positives_per_image: float
    false_positive_joint_fraction: float
    false_positive_confidence_quantiles: list[float]
    counts: dict[str, int] = field(default_factory=dict)

    def error_for(self, joint: str) -> JointError:
        """The fitted error of a joint, by its type or its fallback type."""
        kind = joint_type(joint)
        if kind in self.joint_errors:
            return self.joint_errors[kind]
        if kind in FALLBACK_TYPE and FALLBACK_TYPE[kind] in self.joint_errors:
            return self.joint_errors[FALLBACK_TYPE[kind]]
        raise ValueError(f"detector model {self.name!r} has no error for joint {joint!r}")

    def to_json(self, path: str | Path) -> Path:
        """Write the model as JSON (atomically)."""
        return atomic_write_bytes(path, (json.dumps(asdict(self), indent=1) + "\n").encode())

    @classmethod
    def from_json(cls, path: str | Path) -> DetectorModel:
        """Read a model written by ``to_json``."""
        p = Path(path)
        try:
            doc = json.loads(p.read_text())
            doc["joint_errors"] = {k: JointError(**v) for k, v in doc["joint_errors"].items()}
            return cls(**doc)
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"not a detector model file ({exc})", p,
                                  "write it with polypose.sim.fit (scripts/fit_detector_model.py)") from exc


def shipped_model(name: str = "openpose_shelf") -> DetectorModel:
    """A detector model shipped with polypose (``openpose_shelf``: OpenPose BODY25 on Shelf)."""
    ref = resources.files("polypose.sim") / "data" / f"{name}.json"
    with resources.as_file(ref) as p:
        if not p.is_file():
            raise ValueError(f"no shipped detector model {name!r}")
        return DetectorModel.from_json(p)


@dataclass(frozen=True, eq=False)
class SimulatedDetections:
    """Simulated detections with their truth.

    Attributes
    ----------
    detections : Detections2D
        (C, T, P', J) with P' = people + false-positive slots; people in random slot order per image.
    person : (C, T, P') int
        Which true person each slot is (-1: false positive or empty).
    visibility : (C, T, P, J) int8
        ``Visibility`` of every true joint.
    pixels : (C, T, P, J, 2) px
        True projections.
    """

    detections: Detections2D
    person: NDArray[np.int64]
    visibility: NDArray[np.int8]
    pixels: FloatArray


def _quantile_sample(rng: np.random.Generator, quantiles: list[float], shape: tuple[int, ...]) -> FloatArray:
    return np.interp(rng.random(shape), np.linspace(0, 1, len(quantiles)), quantiles)


def simulate_detections(rng: np.random.Generator, rig: Rig, people: FloatArray, skeleton: Skeleton,
                        model: DetectorModel, frames: NDArray[np.int64] | None = None,
                        heights_m: FloatArray | None = None) -> SimulatedDetections:
    """Detections of ``people`` (T, P, J, 3) m in every camera of ``rig`` as the fitted detector would give them."""
    X = np.asarray(people, float)
    T, P = X.shape[:2]
    C = len(rig)
    vis, px = joint_visibility(rig, X, skeleton, heights_m)  # (C, T, P, J)
    scale = _image_height(px)  # (C, T, P)
    det = _person_detected(rng, vis, model)
    kp, conf = _joint_noise(rng, rig, vis, px, scale, skeleton, model)
    kp, conf = _swaps(rng, kp, conf, skeleton, model)
    kp[~det] = np.nan
    conf[~det] = 0.0
    fp_kp, fp_conf = _false_positives(rng, rig, px, vis, model)
    F = fp_kp.shape[2]
    all_kp = np.concatenate([kp, fp_kp], axis=2)
    all_conf = np.concatenate([conf, fp_conf], axis=2)
    truth = np.concatenate([np.broadcast_to(np.arange(P), (C, T, P)), np.full((C, T, F), -1)], axis=2)
    order = np.argsort(rng.random((C, T, P + F)), axis=-1)  # the detector lists people in no particular order
    all_kp = np.take_along_axis(all_kp, order[..., None, None], axis=2)
    all_conf = np.take_along_axis(all_conf, order[..., None], axis=2)
    truth = np.take_along_axis(truth, order, axis=2)
    truth = np.where((all_conf > 0).any(-1), truth, -1)
    frames = np.arange(T) if frames is None else np.asarray(frames)
    dets = Detections2D(skeleton, tuple(rig.names), frames.astype(np.int64), all_kp, all_conf,
                        np.full((C, T, P + F), -1, np.int64))
    return SimulatedDetections(dets, truth.astype(np.int64), vis, px)


def _image_height(px: FloatArray) -> FloatArray:
    """(C, T, P) px: vertical extent of each person's projected joints (≥ 1 px), NaN when not projected."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN people
        h = np.nanmax(px[..., 1], axis=-1) - np.nanmin(px[..., 1], axis=-1)
    return np.maximum(h, 1.0)


def _person_detected(rng: np.random.Generator, vis: NDArray[np.int8], model: DetectorModel) -> NDArray[np.bool_]:
    present = vis != Visibility.MISSING
    seen = (vis == Visibility.VISIBLE).sum(-1) / np.maximum(present.sum(-1), 1)
    p = np.interp(seen, model.person_bins, model.person_detection_rate)
    in_view = np.isin(vis, (Visibility.VISIBLE, Visibility.OCCLUDED, Visibility.SELF_OCCLUDED)).any(-1)
    return (rng.random(seen.shape) < p) & in_view


def _joint_noise(rng: np.random.Generator, rig: Rig, vis: NDArray[np.int8], px: FloatArray, scale: FloatArray,
                 skeleton: Skeleton, model: DetectorModel) -> tuple[FloatArray, FloatArray]:
    errs = [model.error_for(n) for n in skeleton.joints]
    u = rng.random(vis.shape)
    length = np.stack([np.interp(u[..., j], ERROR_LEVELS, e.length_quantiles) for j, e in enumerate(errs)], -1)
    angle = rng.uniform(0.0, 2 * np.pi, vis.shape)
    length *= scale[..., None]  # (C, T, P, J) px
    kp = px + np.stack([length * np.cos(angle), length * np.sin(angle)], -1)
    miss_p = np.zeros(vis.shape)
    for state, code in zip(STATES, (Visibility.VISIBLE, Visibility.OCCLUDED, Visibility.SELF_OCCLUDED), strict=True):
        miss_p[vis == code] = model.miss_rate[state]
    size = np.array([c.image_size for c in rig], float)[:, None, None, None, :]  # (C, 1, 1, 1, 2)
    border = np.minimum(px, size - 1 - px).min(-1) / scale[..., None]
    seen = np.isin(vis, (Visibility.VISIBLE, Visibility.OCCLUDED, Visibility.SELF_OCCLUDED))
    miss_p = np.where(seen & (border < model.border_margin), np.maximum(miss_p, model.border_miss_rate), miss_p)
    found = seen & (rng.random(vis.shape) >= miss_p)
    conf = np.zeros(vis.shape)
    for state, code in zip(STATES, (Visibility.VISIBLE, Visibility.OCCLUDED, Visibility.SELF_OCCLUDED), strict=True):
        m = found & (vis == code)
        conf[m] = _quantile_sample(rng, model.confidence_quantiles[state], (int(m.sum()),))
    conf = np.clip(conf, 1e-3, 1.0) * found
    kp[~found] = np.nan
    return kp, conf


def _swaps(rng: np.random.Generator, kp: FloatArray, conf: FloatArray, skeleton: Skeleton, model: DetectorModel
           ) -> tuple[FloatArray, FloatArray]:
    perm = skeleton.flip_permutation
    kp, conf = kp.copy(), conf.copy()
    for parts, rate in ((_ARM, model.arm_swap_rate), (_LEG, model.leg_swap_rate)):
        joints = np.array([j for j, n in enumerate(skeleton.joints) if joint_type(n) in parts and perm[j] != j])
        if joints.size == 0:
            continue
        swap = rng.random(kp.shape[:3]) < rate  # (C, T, P)
        src = perm[joints]
        sub_kp, sub_conf = kp[swap], conf[swap]  # boolean indexing copies: swap in the copy, write it back
        sub_kp[:, joints], sub_conf[:, joints] = sub_kp[:, src], sub_conf[:, src]
        kp[swap], conf[swap] = sub_kp, sub_conf
    return kp, conf


def _false_positives(rng: np.random.Generator, rig: Rig, px: FloatArray, vis: NDArray[np.int8],
                     model: DetectorModel) -> tuple[FloatArray, FloatArray]:
    C, T, P, J = vis.shape
    n = rng.poisson(model.false_positives_per_image, (C, T))
    F = int(n.max()) if n.size else 0
    kp = np.full((C, T, F, J, 2), np.nan)
    conf = np.zeros((C, T, F, J))
    if F == 0 or P == 0:
        return kp, conf
    shapes = np.argwhere(np.isfinite(px).all(-1).sum(-1) >= 2)  # (N, 3) (c, t, p) of people with a 2D shape
    if len(shapes) == 0:
        return kp, conf
    for c, t in zip(*np.nonzero(n), strict=True):
        w, h = rig[c].image_size
        for f in range(n[c, t]):
            src = px[tuple(shapes[rng.integers(len(shapes))])]  # a person's 2D shape from anywhere
            shape = (src - np.nanmean(src, axis=0)) * rng.uniform(0.5, 1.2)
            pts = shape + rng.uniform([0, 0], [w, h])
            keep = (rng.random(J) < model.false_positive_joint_fraction) & np.isfinite(pts).all(-1)
            keep &= (pts >= 0).all(-1) & (pts[:, 0] <= w - 1) & (pts[:, 1] <= h - 1)
            kp[c, t, f] = np.where(keep[:, None], pts, np.nan)
            conf[c, t, f] = np.where(keep, _quantile_sample(rng, model.false_positive_confidence_quantiles, (J,)), 0)
    return kp, conf
