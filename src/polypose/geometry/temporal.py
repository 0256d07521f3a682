"""Filters over time for 3D joint trajectories (T, ..., 3): gap filling, zero-phase low-pass, bone-length outliers.

All work on NaN-marked missing samples and return masks of what they changed, so the caller can mark
interpolated joints as such (never silently).
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.signal import butter, sosfiltfilt

from ..conventions import FloatArray
from ..options import check_options


@dataclass(frozen=True)
class SmoothingOptions:
    """Temporal post-processing of a reconstruction.

    Attributes
    ----------
    cutoff_hz : float or None
        Butterworth low-pass cutoff (zero-phase, forward-backward). 6 Hz is the biomechanics default for walking
        and everyday movement; raise it for fast sport. None = no smoothing.
    order : int
        Butterworth order (the forward-backward pass doubles it).
    max_gap_s : float
        Gaps up to this long are filled by cubic interpolation between the neighbouring samples and marked
        interpolated; longer gaps stay missing.
    bone_tolerance : float
        A joint whose every bone to a seen neighbour deviates from the person's median length by more than this
        fraction is dropped as an outlier (then filled if the gap is short). None = off.
    rigid_bones : bool
        Last, give every bone of a person its median length over the sequence in every frame, moving the joints
        the least (:func:`rigid_bones`): a person has one skeleton, which is what a BVH or an OpenSim model
        carries, so exports reproduce the reconstruction.
    """

    cutoff_hz: float | None = 6.0
    order: int = 2
    max_gap_s: float = 0.25
    bone_tolerance: float | None = 0.35
    rigid_bones: bool = True

    def __post_init__(self) -> None:
        check_options(self, positive=("cutoff_hz", "bone_tolerance"), non_negative=("max_gap_s",),
                      at_least={"order": 1})


def fill_gaps(x: FloatArray, max_gap: int) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Fill interior gaps of at most ``max_gap`` samples in trajectories (T, ..., D) by cubic Hermite interpolation.

    Returns the filled array and a (T, ...) mask of the filled samples. Gaps at the start or end stay NaN.
    """
    from scipy.interpolate import PchipInterpolator

    x = np.asarray(x, float)
    T = x.shape[0]
    flat = x.reshape(T, -1, x.shape[-1])
    out = flat.copy()
    filled = np.zeros(flat.shape[:2], bool)
    t = np.arange(T)
    for i in range(flat.shape[1]):
        ok: NDArray[np.bool_] = np.asarray(np.isfinite(flat[:, i]).all(-1))
        if ok.sum() < 2 or ok.all():
            continue
        missing = _short_interior_gaps(ok, max_gap)
        if missing.any():
            f = PchipInterpolator(t[ok], flat[ok, i], axis=0)  # monotone between samples: no overshoot
            out[missing, i] = f(t[missing])
            filled[missing, i] = True
    return out.reshape(x.shape), filled.reshape(x.shape[:-1])


def _short_interior_gaps(ok: NDArray[np.bool_], max_gap: int) -> NDArray[np.bool_]:
    """Mask of the missing samples lying in interior runs of at most ``max_gap``."""
    out = np.zeros_like(ok)
    idx = np.nonzero(ok)[0]
    for a, b in itertools.pairwise(idx):
        if 1 < b - a <= max_gap + 1:
            out[a + 1:b] = True
    return out


def lowpass(x: FloatArray, fps: float, cutoff_hz: float, order: int = 2) -> FloatArray:
    """Zero-phase Butterworth low-pass of (T, ..., D) trajectories, run on each run of finite samples.

    Runs too short for the filter's padding are left as they are.
    """
    x = np.asarray(x, float)
    if not 0 < cutoff_hz < fps / 2:
        raise ValueError(f"cutoff_hz must lie in (0, fps/2 = {fps / 2:g}), got {cutoff_hz}")
    sos = butter(order, cutoff_hz, btype="low", fs=fps, output="sos")
    pad = 3 * (2 * len(sos) + 1)
    T = x.shape[0]
    flat = x.reshape(T, -1, x.shape[-1])
    out = flat.copy()
    for i in range(flat.shape[1]):
        ok: NDArray[np.bool_] = np.asarray(np.isfinite(flat[:, i]).all(-1))
        for a, b in _runs(ok):
            if b - a > pad:
                out[a:b, i] = sosfiltfilt(sos, flat[a:b, i], axis=0)
    return out.reshape(x.shape)


def _runs(ok: NDArray[np.bool_]) -> list[tuple[int, int]]:
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    return list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0], strict=True))


def bone_length_outliers(x: FloatArray, bones: NDArray[np.intp], tolerance: float) -> NDArray[np.bool_]:
    """(T, J) joints of one person (T, J, 3) whose every bone to a seen neighbour is off its median length.

    A bone is off when its length differs from the sequence median by more than ``tolerance`` x median; a
    joint is an outlier when all its measurable bones are off (one bad neighbour does not condemn it).
    """
    x = np.asarray(x, float)
    T, J = x.shape[:2]
    length = np.linalg.norm(x[:, bones[:, 0]] - x[:, bones[:, 1]], axis=-1)  # (T, B)
    with np.errstate(all="ignore"), warnings.catch_warnings():  # a bone never seen has no median: NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(length, axis=0)
        off = np.abs(length - med) > tolerance * med
    seen = np.isfinite(length)
    n_bones = np.zeros((T, J), int)
    n_off = np.zeros((T, J), int)
    for b, (i, j) in enumerate(bones):
        for k in (i, j):
            n_bones[:, k] += seen[:, b]
            n_off[:, k] += seen[:, b] & off[:, b]
    return (n_bones > 0) & (n_off == n_bones)


def rigid_bones(x: FloatArray, bones: NDArray[np.intp], iterations: int = 30, lengths: FloatArray | None = None
                ) -> FloatArray:
    """One person's joints (T, J, 3) with every bone at one length: its median over the sequence (or ``lengths``).

    Each frame is moved to the nearest pose with those lengths by cyclic projection onto the bone constraints
    (each round moves both ends of every bone half its error along the bone, as position-based dynamics do);
    30 rounds bring BODY25 and BlazePose skeletons within 0.1 mm of their lengths. Bones with a missing end are
    left alone; NaN joints stay NaN.
    """
    y = np.array(x, float)
    if lengths is None:
        with warnings.catch_warnings():  # a bone never seen has no median: NaN, and is skipped
            warnings.simplefilter("ignore", RuntimeWarning)
            lengths = np.nanmedian(np.linalg.norm(y[:, bones[:, 1]] - y[:, bones[:, 0]], axis=-1), axis=0)
    _project_bones(y, np.ascontiguousarray(bones, np.int64), np.asarray(lengths, float), iterations)
    return y


@numba.njit(cache=True)
def _project_bones(y, bones, lengths, iterations):  # pragma: no cover - compiled
    T = y.shape[0]
    for t in range(T):
        for _ in range(iterations):
            for k in range(bones.shape[0]):
                L = lengths[k]
                a, b = bones[k, 0], bones[k, 1]
                d0, d1, d2 = y[t, b, 0] - y[t, a, 0], y[t, b, 1] - y[t, a, 1], y[t, b, 2] - y[t, a, 2]
                n = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                if not (np.isfinite(L) and np.isfinite(n) and n > 1e-9):
                    continue
                f = 0.5 * (n - L) / n
                y[t, a, 0] += f * d0
                y[t, a, 1] += f * d1
                y[t, a, 2] += f * d2
                y[t, b, 0] -= f * d0
                y[t, b, 1] -= f * d1
                y[t, b, 2] -= f * d2
