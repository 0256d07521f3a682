"""Similarity (scale, rotation, translation) alignment of point sets: Umeyama's closed form."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..conventions import FloatArray, check_shape


@dataclass(frozen=True)
class Similarity:
    """``X_dst = scale * R @ X_src + t``.

    Attributes
    ----------
    scale : float
    R : (3, 3)
    t : (3,)
    """

    scale: float
    R: FloatArray
    t: FloatArray

    def apply(self, X: ArrayLike) -> FloatArray:
        """Map points (..., 3) from the source frame to the destination frame."""
        X = check_shape("X", X, ("...", 3))
        return self.scale * X @ self.R.T + self.t


def align_similarity(src: ArrayLike, dst: ArrayLike, with_scale: bool = True) -> Similarity:
    """Least-squares similarity taking ``src`` (N, 3) onto ``dst`` (N, 3) (Umeyama 1991).

    Rows with a NaN in either set are ignored; needs >= 3 non-collinear rows, else returns the identity
    with scale NaN (an expected failure, not an exception).
    """
    a = check_shape("src", src, ("N", 3))
    b = check_shape("dst", dst, ("N", 3))
    ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
    a, b = a[ok], b[ok]
    if len(a) < 3:
        return Similarity(float("nan"), np.eye(3), np.zeros(3))
    mu_a, mu_b = a.mean(0), b.mean(0)
    A, B = a - mu_a, b - mu_b
    cov = B.T @ A / len(a)
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    var_a = (A * A).sum() / len(a)
    if S[1] < 1e-12 * max(S[0], 1e-300) or var_a <= 0:
        return Similarity(float("nan"), np.eye(3), np.zeros(3))
    scale = float(np.trace(np.diag(S) @ D) / var_a) if with_scale else 1.0
    return Similarity(scale, R, mu_b - scale * R @ mu_a)
