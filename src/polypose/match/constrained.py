"""Cross-view matching as constrained clustering (uncalibrated multi-view multi-person paper, §3.1).

Detections d = (view i, person j) are assigned to clusters (people) k under the paper's rules:

* Rule 1 — a person is seen in at least two views: ``Σ_ij W_ij^k ≥ 2``;
* Rule 2 — at most N matches per person (N views): implied by Rule 3;
* Rule 3 — no two detections of one view in the same person: ``Σ_j W_ij^k ≤ 1``.

The assignment step (E-step) is the linear program of Eq. 1 under Rules 2-3, which decouples by view: for view i
it is a rectangular assignment of its detections to clusters (plus "nobody" at ``max_cost``), solved exactly
(Hungarian, scipy). Rule 1 couples views; it is enforced by dissolving clusters with fewer than two members
and solving again. Unlike the paper, a detection may stay unassigned (bystanders seen in one view, false
positives): Eq. 1's ``Σ_k W = 1`` becomes ``≤ 1`` with the cost of "nobody" as the gate.

What a cluster centre is depends on the caller: a mean feature vector (Eq. 5, :func:`constrained_kmeans`, for
appearance embeddings) or a triangulated 3D skeleton (``polypose.match.calibrated``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from ..conventions import FloatArray


def assign_to_clusters(cost: ArrayLike, view: ArrayLike, max_cost: float) -> NDArray[np.int64]:
    """Exact E-step under Rules 2-3: each detection to one cluster or nobody, one detection per view and cluster.

    Parameters
    ----------
    cost : (D, K)
        Cost of detection d in cluster k; ``inf`` = forbidden.
    view : (D,) int
        View of each detection.
    max_cost : float
        Cost of leaving a detection unassigned; a pair costing more is never made.

    Returns
    -------
    (D,) cluster index, -1 = unassigned.
    """
    cost = np.asarray(cost, float)
    view = np.asarray(view)
    D, K = cost.shape
    labels = np.full(D, -1, dtype=np.int64)
    if D == 0 or K == 0:
        return labels
    big = 1e3 * max(max_cost, 1.0) + 1e6
    for v in np.unique(view):
        rows = np.nonzero(view == v)[0]
        c = np.where(np.isfinite(cost[rows]) & (cost[rows] <= max_cost), cost[rows], big)
        # "nobody" columns, one per detection, so every detection can opt out at max_cost
        full = np.hstack([c, np.full((len(rows), len(rows)), max_cost)])
        r, k = linear_sum_assignment(full)
        ok = (k < K) & (full[r, k] < big)
        labels[rows[r[ok]]] = k[ok]
    return labels


def enforce_min_views(labels: ArrayLike, min_views: int = 2) -> NDArray[np.int64]:
    """Rule 1: dissolve clusters with fewer than ``min_views`` members (their detections become -1)."""
    out = np.asarray(labels, dtype=np.int64).copy()
    ks, counts = np.unique(out[out >= 0], return_counts=True)
    for k in ks[counts < min_views]:
        out[out == k] = -1
    return out


def constrained_kmeans(features: ArrayLike, view: ArrayLike, centres: ArrayLike, max_cost: float = np.inf,
                       max_iterations: int = 50) -> tuple[NDArray[np.int64], FloatArray]:
    """The paper's E-M (Eq. 1-5) on feature vectors: half squared L2 cost, constrained assignment, mean update.

    Parameters
    ----------
    features : (D, F)
        One feature per detection (e.g. L2-normalised appearance embeddings).
    view : (D,) int
    centres : (K, F)
        Initial cluster centres (K = number of people).
    max_cost : float
        Cost of leaving a detection unassigned (``inf``: every detection is assigned when Rule 3 allows).

    Returns
    -------
    labels : (D,) int, -1 = unassigned
    centres : (K, F), a centre without members keeps its previous value (Eq. 5).
    """
    x = np.asarray(features, float)
    C = np.asarray(centres, float).copy()
    gate = max_cost if np.isfinite(max_cost) else 1e12
    labels = np.full(len(x), -2, dtype=np.int64)
    for _ in range(max_iterations):
        cost = 0.5 * ((x[:, None, :] - C[None, :, :]) ** 2).sum(-1)
        new = enforce_min_views(assign_to_clusters(cost, view, gate))
        if np.array_equal(new, labels):
            break
        labels = new
        for k in range(len(C)):
            members = labels == k
            if members.any():
                C[k] = x[members].mean(0)
    return labels, C
