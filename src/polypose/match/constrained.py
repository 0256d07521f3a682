"""Cross-view matching as constrained clustering (uncalibrated multi-view multi-person paper, §3.1).

Detections d = (view i, person j) are assigned to clusters (people) k under the paper's rules:

* Rule 1 — a person is seen in at least two views: ``Σ_ij W_ij^k ≥ 2``;
* Rule 2 — at most N matches per person (N views): implied by Rule 3;
* Rule 3 — no two detections of one view in the same person: ``Σ_j W_ij^k ≤ 1``.

The assignment step (E-step) is the linear program of Eq. 1 under Rules 2-3, which decouples by view: for view i
it is a rectangular assignment of its detections to clusters (plus "nobody" at ``max_cost``), solved exactly
(Hungarian, scipy). Rule 1 couples views; it is enforced by dissolving clusters with fewer than two members
and solving again. :func:`assign_exact` solves the whole integer programme with Rule 1 as a constraint (HiGHS,
through scipy's ``milp``), to measure the difference: ``make bench-calibrate`` compares them on real frames.
Unlike the paper, a detection may stay unassigned (bystanders seen in one view, false positives): Eq. 1's
``Σ_k W = 1`` becomes ``≤ 1`` with the cost of "nobody" as the gate.

What a cluster centre is depends on the caller: a mean feature vector (Eq. 5, :func:`constrained_kmeans`, for
appearance embeddings) or a triangulated 3D skeleton (``polypose.match.calibrated``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import Bounds, LinearConstraint, linear_sum_assignment, milp
from scipy.sparse import coo_matrix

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


def assign_exact(cost: ArrayLike, view: ArrayLike, max_cost: float, min_views: int = 2) -> NDArray[np.int64]:
    """The E-step as one integer programme with Rules 1-3 as constraints (HiGHS branch and bound).

    Binary x_dk (detection d in cluster k) and y_k (cluster k used): minimise Σ (cost_dk - max_cost) x_dk subject to
    Σ_k x_dk ≤ 1, Σ_{d in view v} x_dk ≤ 1 (Rule 3), x_dk ≤ y_k and Σ_d x_dk ≥ min_views y_k (Rule 1). Pairs
    costing more than ``max_cost`` (or ``inf``) are not variables. Same arguments and result as
    :func:`assign_to_clusters` followed by :func:`enforce_min_views`.
    """
    cost = np.asarray(cost, float)
    view = np.asarray(view)
    D, K = cost.shape
    labels = np.full(D, -1, dtype=np.int64)
    d_idx, k_idx = np.nonzero(np.isfinite(cost) & (cost <= max_cost))
    n = len(d_idx)
    if n == 0:
        return labels
    c = np.concatenate([cost[d_idx, k_idx] - max_cost, np.zeros(K)])  # saving against "nobody"; y costs nothing
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    lo: list[float] = []
    hi: list[float] = []

    def add(r_cols: NDArray[np.int64], r_vals: NDArray[np.float64], low: float, high: float) -> None:
        rows.extend([len(lo)] * len(r_cols))
        cols.extend(r_cols.tolist())
        vals.extend(r_vals.tolist())
        lo.append(low)
        hi.append(high)

    var = np.arange(n)
    for d in np.unique(d_idx):  # one cluster per detection at most
        sel = var[d_idx == d]
        add(sel, np.ones(len(sel)), -np.inf, 1.0)
    for v in np.unique(view):  # Rule 3
        for k in range(K):
            sel = var[(view[d_idx] == v) & (k_idx == k)]
            if len(sel) > 1:
                add(sel, np.ones(len(sel)), -np.inf, 1.0)
    for i in var:  # x_dk ≤ y_k
        add(np.array([i, n + k_idx[i]]), np.array([1.0, -1.0]), -np.inf, 0.0)
    for k in range(K):  # Rule 1: Σ_d x_dk - min_views y_k ≥ 0
        sel = var[k_idx == k]
        add(np.append(sel, n + k), np.append(np.ones(len(sel)), -float(min_views)), 0.0, np.inf)
    A = coo_matrix((vals, (rows, cols)), shape=(len(lo), n + K))
    res = milp(c, constraints=LinearConstraint(A, lo, hi), integrality=np.ones(n + K), bounds=Bounds(0, 1))
    if res.x is None:
        return labels
    chosen = res.x[:n] > 0.5
    labels[d_idx[chosen]] = k_idx[chosen]
    return labels


def enforce_min_views(labels: ArrayLike, min_views: int = 2) -> NDArray[np.int64]:
    """Rule 1: dissolve clusters with fewer than ``min_views`` members (their detections become -1)."""
    out = np.asarray(labels, dtype=np.int64).copy()
    ks, counts = np.unique(out[out >= 0], return_counts=True)
    for k in ks[counts < min_views]:
        out[out == k] = -1
    return out


def constrained_kmeans(features: ArrayLike, view: ArrayLike, centres: ArrayLike, max_cost: float = np.inf,
                       max_iterations: int = 50, exact: bool = False) -> tuple[NDArray[np.int64], FloatArray]:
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
    exact : bool
        Solve each E-step as one integer programme with Rule 1 inside (:func:`assign_exact`) instead of per-view
        Hungarian assignments and dissolving.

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
        new = assign_exact(cost, view, gate) if exact else enforce_min_views(assign_to_clusters(cost, view, gate))
        if np.array_equal(new, labels):
            break
        labels = new
        for k in range(len(C)):
            members = labels == k
            if members.any():
                C[k] = x[members].mean(0)
    return labels, C
