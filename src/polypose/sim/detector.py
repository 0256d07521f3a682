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

import numba
import numpy as np
from numpy.typing import NDArray

from ..camera import Rig
from ..conventions import FloatArray
from ..detections import Detections2D
from ..errors import FileFormatError
from ..io.atomic import atomic_write_bytes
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


#: Time-freezes simulated per pass: long scenes go through in chunks that stay in the CPU caches (measured on the
#: 31-camera dome: 50 per pass ~1.7x faster than 500 at once).
CHUNK_FRAMES = 50


def simulate_detections(rng: np.random.Generator, rig: Rig, people: FloatArray, skeleton: Skeleton,
                        model: DetectorModel, frames: NDArray[np.int64] | None = None,
                        heights_m: FloatArray | None = None) -> SimulatedDetections:
    """Detections of ``people`` (T, P, J, 3) m in every camera of ``rig`` as the fitted detector would give them.

    ``heights_m`` : (T, P) or (P,) statures for the capsules (default: from the joints).
    """
    X = np.asarray(people, float)
    T, P, J = X.shape[:3]
    C = len(rig)
    frames = np.arange(T) if frames is None else np.asarray(frames)
    h = None if heights_m is None else np.broadcast_to(np.asarray(heights_m, float), X.shape[:2])
    n_fp = rng.poisson(model.false_positives_per_image, (C, T))
    S = P + (int(n_fp.max()) if n_fp.size else 0)
    kp, conf = np.empty((C, T, S, J, 2)), np.empty((C, T, S, J))
    truth = np.empty((C, T, S), np.int64)
    vis, px = np.empty((C, T, P, J), np.int8), np.empty((C, T, P, J, 2))
    for s in range(0, T, CHUNK_FRAMES):
        part = slice(s, s + CHUNK_FRAMES)
        _simulate(rng, rig, X[part], skeleton, model, None if h is None else h[part], n_fp[:, part],
                  kp[:, part], conf[:, part], truth[:, part], vis[:, part], px[:, part])
    dets = Detections2D(skeleton, tuple(rig.names), frames.astype(np.int64), kp, conf, np.full((C, T, S), -1))
    return SimulatedDetections(dets, truth, vis, px)


def _simulate(rng: np.random.Generator, rig: Rig, X: FloatArray, skeleton: Skeleton, model: DetectorModel,
              heights_m: FloatArray | None, n_fp: NDArray[np.int64], out_kp: FloatArray, out_conf: FloatArray,
              out_truth: NDArray[np.int64], out_vis: NDArray[np.int8], out_px: FloatArray) -> None:
    """One chunk of time-freezes, written into the ``out_*`` views (S slots per image)."""
    T, P = X.shape[:2]
    C, S = len(rig), out_kp.shape[2]
    vis, px = joint_visibility(rig, X, skeleton, heights_m)  # (C, T, P, J)
    out_vis[...], out_px[...] = vis, px
    scale = _image_height(px)  # (C, T, P)
    det = _person_detected(rng, vis, model)
    kp, conf = _joint_noise(rng, rig, vis, px, scale, skeleton, model)
    kp, conf = _swaps(rng, kp, conf, skeleton, model)
    kp[~det] = np.nan
    conf[~det] = 0.0
    fp_kp, fp_conf = _false_positives(rng, rig, px, n_fp, S - P, model)
    order = np.argsort(rng.random((C, T, S)), axis=-1)  # the detector lists people in no particular order
    _assemble(kp, conf, fp_kp, fp_conf, order, out_kp, out_conf, out_truth)


@numba.njit(cache=True, boundscheck=False)
def _assemble(kp: FloatArray, conf: FloatArray, fp_kp: FloatArray, fp_conf: FloatArray, order: NDArray[np.intp],
              out_kp: FloatArray, out_conf: FloatArray, truth: NDArray[np.int64]) -> None:
    """People then false positives, slot s of an image taking entry order[s]; truth -1 for empty slots."""
    C, T, P = kp.shape[0], kp.shape[1], kp.shape[2]
    for c in range(C):
        for t in range(T):
            for s in range(order.shape[2]):
                k = order[c, t, s]
                src_kp = kp[c, t, k] if k < P else fp_kp[c, t, k - P]
                src_conf = conf[c, t, k] if k < P else fp_conf[c, t, k - P]
                out_kp[c, t, s] = src_kp
                out_conf[c, t, s] = src_conf
                truth[c, t, s] = k if k < P and src_conf.max() > 0 else -1


@numba.njit(cache=True, boundscheck=False)
def _image_height(px: FloatArray) -> FloatArray:
    """(C, T, P) px: vertical extent of each person's projected joints (≥ 1 px)."""
    C, T, P, J = px.shape[0], px.shape[1], px.shape[2], px.shape[3]
    out = np.ones((C, T, P))
    for c in range(C):
        for t in range(T):
            for p in range(P):
                lo, hi = np.inf, -np.inf
                for j in range(J):
                    v = px[c, t, p, j, 1]
                    if np.isfinite(v):
                        lo, hi = min(lo, v), max(hi, v)
                if hi > lo + 1.0:
                    out[c, t, p] = hi - lo
    return out


def _person_detected(rng: np.random.Generator, vis: NDArray[np.int8], model: DetectorModel) -> NDArray[np.bool_]:
    present = vis != Visibility.MISSING
    seen = (vis == Visibility.VISIBLE).sum(-1) / np.maximum(present.sum(-1), 1)
    p = np.interp(seen, model.person_bins, model.person_detection_rate)
    in_view = np.isin(vis, (Visibility.VISIBLE, Visibility.OCCLUDED, Visibility.SELF_OCCLUDED)).any(-1)
    return (rng.random(seen.shape) < p) & in_view


def _joint_noise(rng: np.random.Generator, rig: Rig, vis: NDArray[np.int8], px: FloatArray, scale: FloatArray,
                 skeleton: Skeleton, model: DetectorModel) -> tuple[FloatArray, FloatArray]:
    """Steps 2, 3 and 5 of the model for every joint: misses, position errors, confidences."""
    lengths = np.array([model.error_for(n).length_quantiles for n in skeleton.joints])  # (J, L)
    conf_q = np.array([model.confidence_quantiles[s] for s in STATES])  # (3, 11)
    miss = np.array([model.miss_rate[s] for s in STATES])
    size = np.array([c.image_size for c in rig], float)
    u = rng.random(vis.shape + (4,))  # miss, length, angle, confidence
    kp = np.empty(px.shape)
    conf = np.empty(vis.shape)
    _joint_kernel(vis, px, scale, u, lengths, np.asarray(ERROR_LEVELS), conf_q, miss, model.border_margin,
                  model.border_miss_rate, size, kp, conf)
    return kp, conf


@numba.njit(cache=True, boundscheck=False)
def _interp(u: float, levels: FloatArray, values: FloatArray) -> float:
    """Piecewise-linear inverse CDF: the value at cumulative level u."""
    k = int(np.searchsorted(levels, u)) - 1
    k = min(max(k, 0), len(levels) - 2)
    w = (u - levels[k]) / (levels[k + 1] - levels[k])
    return values[k] + w * (values[k + 1] - values[k])


@numba.njit(cache=True, parallel=True, boundscheck=False)
def _joint_kernel(vis: NDArray[np.int8], px: FloatArray, scale: FloatArray, u: FloatArray, lengths: FloatArray,
                  levels: FloatArray, conf_q: FloatArray, miss: FloatArray, border_margin: float,
                  border_miss: float, size: FloatArray, kp: FloatArray, conf: FloatArray) -> None:
    C, T, P, J = vis.shape
    conf_levels = np.linspace(0.0, 1.0, conf_q.shape[1])
    for ct in numba.prange(C * T):
        c, t = ct // T, ct % T
        for p in range(P):
            for j in range(J):
                code = vis[c, t, p, j]
                kp[c, t, p, j, 0] = np.nan
                kp[c, t, p, j, 1] = np.nan
                conf[c, t, p, j] = 0.0
                if code != 0 and code != 3 and code != 4:  # not in the image: never detected
                    continue
                state = 0 if code == 0 else code - 2  # visible, occluded, self-occluded
                x, y = px[c, t, p, j, 0], px[c, t, p, j, 1]
                border = min(x, y, size[c, 0] - 1 - x, size[c, 1] - 1 - y) / scale[c, t, p]
                p_miss = max(miss[state], border_miss) if border < border_margin else miss[state]
                r = u[c, t, p, j]
                if r[0] < p_miss:
                    continue
                length = _interp(r[1], levels, lengths[j]) * scale[c, t, p]
                angle = 2.0 * np.pi * r[2]
                kp[c, t, p, j, 0] = x + length * np.cos(angle)
                kp[c, t, p, j, 1] = y + length * np.sin(angle)
                conf[c, t, p, j] = min(max(_interp(r[3], conf_levels, conf_q[state]), 1e-3), 1.0)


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


def _false_positives(rng: np.random.Generator, rig: Rig, px: FloatArray, n: NDArray[np.int64], F: int,
                     model: DetectorModel) -> tuple[FloatArray, FloatArray]:
    """Step 6: (C, T, F, J, 2) px and (C, T, F, J) false positives, ``n`` (C, T) of them per image."""
    C, T, _, J = px.shape[:4]
    kp = np.full((C, T, F, J, 2), np.nan)
    conf = np.zeros((C, T, F, J))
    shapes = np.argwhere(np.isfinite(px).all(-1).sum(-1) >= 2)  # (N, 3) (c, t, p) of people with a 2D shape
    if F == 0 or len(shapes) == 0:
        return kp, conf
    cam, frame = np.repeat(np.arange(C * T), n.ravel()) // T, np.repeat(np.arange(C * T), n.ravel()) % T
    slot = np.arange(len(cam)) - np.repeat(np.cumsum(n.ravel()) - n.ravel(), n.ravel())  # k-th of its image
    src = px[tuple(shapes[rng.integers(len(shapes), size=len(cam))].T)]  # (N, J, 2) someone's 2D shape
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        centred = (src - np.nanmean(src, axis=1, keepdims=True)) * rng.uniform(0.5, 1.2, (len(cam), 1, 1))
    wh = np.array([c.image_size for c in rig], float)[cam]  # (N, 2)
    pts = centred + (rng.random((len(cam), 2)) * wh)[:, None]
    keep = (rng.random((len(cam), J)) < model.false_positive_joint_fraction) & np.isfinite(pts).all(-1)
    keep &= (pts >= 0).all(-1) & (pts <= wh[:, None] - 1).all(-1)
    levels = np.linspace(0, 1, len(model.false_positive_confidence_quantiles))
    scores = np.interp(rng.random((len(cam), J)), levels, model.false_positive_confidence_quantiles)
    kp[cam, frame, slot] = np.where(keep[..., None], pts, np.nan)
    conf[cam, frame, slot] = np.where(keep, scores, 0.0)
    return kp, conf
