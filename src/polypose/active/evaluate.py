"""ACTOR's evaluation (§4.1-4.2).

Table 1 (auto mode and 2-10 cameras), Fig. 2 (error vs cameras), Fig. 3 (error vs budget B), means and standard
errors over seeds, the ablations ACTOR-ob and ACTOR-ntf, runtime per active-view.

Every method sees the same episodes (same detections, same initial camera) and uses the same matching,
triangulation and fusion. A seed changes the detector noise and the initial camera of every test scene.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..conventions import FloatArray
from .baselines import MaxAzimSelector, OracleSelector, RandomSelector
from .data import SceneSource
from .env import Selector, errors_mm, run_sequence
from .episode import Episode, Truth
from .policy import PolicyNet, PolicySelector

METHODS = ("actor", "actor_ob", "actor_ntf", "random", "max_azim", "oracle")
FIXED = tuple(range(2, 11))


def _selector(method: str, truth: Truth, seed: int, nets: dict[str, PolicyNet]) -> tuple[Selector, bool]:
    """(selector, temporal fusion) of a method."""
    rng = np.random.default_rng([seed, 3])
    if method in ("actor", "actor_ntf"):
        return PolicySelector(nets["actor"]), method == "actor"
    if method == "actor_ob":
        return PolicySelector(nets["actor_ob"]), True
    if method == "random":
        return RandomSelector(rng), True
    if method == "max_azim":
        return MaxAzimSelector(rng), True
    if method == "oracle":
        return OracleSelector(truth), True
    raise ValueError(f"unknown method {method!r}; known: {METHODS}")


def _score(ep: Episode, truth: Truth, method: str, seed: int, nets: dict[str, PolicyNet], budget: int = 10,
           fixed: int | None = None) -> tuple[float, float, float, float]:
    """(error mm, hip-aligned mm, cameras per active-view, seconds per active-view)."""
    sel, fusion = _selector(method, truth, seed, nets)
    t0 = time.perf_counter()
    res = run_sequence(ep, sel, budget=budget, fixed_cameras=fixed, temporal_fusion=fusion)
    dt = (time.perf_counter() - t0) / ep.n_steps
    err, hip = errors_mm(res.estimates, truth)
    return err, hip, res.mean_cameras, dt


def evaluate(source: SceneSource, nets: dict[str, PolicyNet], kinds: Sequence[str] = ("multi", "single"),
             scenes: int = 4, seeds: int = 5, methods: Sequence[str] | None = None, budgets: Sequence[int] = FIXED,
             progress: Callable[[str], None] | None = None,
             episodes: Callable[[str, int, int], tuple[Episode, Truth]] | None = None) -> dict[str, Any]:
    """The whole evaluation. ``episodes(kind, index, seed)`` overrides the test split (e.g. Panoptic ground truth).

    Returns ``{kind: {method: {"auto": {...}, "fixed": {"2".."10": {...}}, "budget": {"2".."10": {...}}}}}`` with
    ``error_mm``, ``error_se``, ``hip_aligned_mm``, ``hip_aligned_se`` (and ``cameras``, ``seconds_per_view`` in
    auto), means over seeds of the mean over scenes, standard errors over seeds.
    """
    methods = [m for m in (methods or METHODS) if not m.startswith("actor") or
               ("actor_ob" if m == "actor_ob" else "actor") in nets]
    get = episodes or (lambda kind, i, s: source.evaluation("test", kind, i, s))
    out: dict[str, Any] = {}
    for kind in kinds:
        per: dict[str, dict[str, list[list[tuple[float, ...]]]]] = {m: {} for m in methods}
        for seed in range(seeds):
            eps = [get(kind, i, seed) for i in range(scenes)]
            for m in methods:
                rows = per[m]
                rows.setdefault("auto", []).append([_score(e, t, m, seed, nets) for e, t in eps])
                for k in FIXED:
                    rows.setdefault(f"fixed{k}", []).append([_score(e, t, m, seed, nets, fixed=k) for e, t in eps])
                for b in budgets:
                    rows.setdefault(f"budget{b}", []).append([_score(e, t, m, seed, nets, budget=b) for e, t in eps])
                if progress is not None:
                    progress(f"{kind} seed {seed} {m}")
        out[kind] = {m: _summarise(per[m], budgets) for m in methods}
    return out


def _summarise(rows: dict[str, list[list[tuple[float, ...]]]], budgets: Sequence[int]) -> dict[str, Any]:
    def stats(key: str, extra: bool = False) -> dict[str, float]:
        a = np.array(rows[key])  # (seeds, scenes, 4)
        per_seed = a.mean(axis=1)  # (seeds, 4)
        se = per_seed.std(axis=0, ddof=1) / np.sqrt(len(per_seed)) if len(per_seed) > 1 else np.zeros(4)
        d = {"error_mm": round(float(per_seed[:, 0].mean()), 1), "error_se": round(float(se[0]), 1),
             "hip_aligned_mm": round(float(per_seed[:, 1].mean()), 1), "hip_aligned_se": round(float(se[1]), 1)}
        if extra:
            d |= {"cameras": round(float(per_seed[:, 2].mean()), 2),
                  "seconds_per_view": round(float(per_seed[:, 3].mean()), 4)}
        return d

    return {"auto": stats("auto", extra=True), "fixed": {str(k): stats(f"fixed{k}") for k in FIXED},
            "budget": {str(b): stats(f"budget{b}", extra=True) for b in budgets}}


def table1(result: dict[str, Any]) -> str:
    """Markdown in the layout of the paper's Table 1 (total error, then hip-aligned, per method and data)."""
    head = "| model | data | auto (cameras) | " + " | ".join(str(k) for k in FIXED) + " |"
    lines = [head, "|" + "---|" * (3 + len(FIXED))]
    for kind, methods in result.items():
        for m, r in methods.items():
            a = r["auto"]
            lines.append(f"| {m} | {kind} | {a['error_mm']:.1f} ± {a['error_se']:.1f} ({a['cameras']:.2f}) | "
                         + " | ".join(f"{r['fixed'][str(k)]['error_mm']:.1f}" for k in FIXED) + " |")
            lines.append(f"| | hip-aligned | {a['hip_aligned_mm']:.1f} ± {a['hip_aligned_se']:.1f} | "
                         + " | ".join(f"{r['fixed'][str(k)]['hip_aligned_mm']:.1f}" for k in FIXED) + " |")
    return "\n".join(lines)


def plot_figures(result: dict[str, Any], folder: str | Path) -> list[Path]:
    """Fig. 2 (error vs cameras) and Fig. 3 (error vs budget B), one panel per data kind, error bars = SE."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for fig_name, key, xlabel in (("fig2_error_vs_cameras.png", "fixed", "cameras per active-view"),
                                  ("fig3_error_vs_budget.png", "budget", "exploration budget B")):
        fig, axes = plt.subplots(1, len(result), figsize=(5.5 * len(result), 4), squeeze=False)
        for ax, (kind, methods) in zip(axes[0], result.items(), strict=True):
            for m, r in methods.items():
                xs = sorted(int(k) for k in r[key])
                ax.errorbar(xs, [r[key][str(x)]["error_mm"] for x in xs], [r[key][str(x)]["error_se"] for x in xs],
                            label=m, capsize=2, marker="o", ms=3)
            ax.set_title(f"{kind}-person test scenes")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("mean 3D error per joint (mm)")
            ax.set_yscale("log")
            ax.legend(fontsize=8)
        fig.tight_layout()
        p = folder / fig_name
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


SHELF_FIXED = (2, 3, 4)
SHELF_METHODS = ("actor", "random", "max_azim", "oracle")


def paper_fill(points: FloatArray) -> FloatArray:
    """(T, P, J, 3) with each missing joint of a present person at the mean of its joints (the paper's rule).

    ``env.fuse`` without a previous estimate; an absent person stays NaN.
    """
    from .env import fuse

    nowhere = np.full(3, np.nan)
    return np.stack([fuse(p, np.isfinite(p).all(-1), None, nowhere) for p in points])


def shelf_oracle_truth(ep: Any, gt_points: FloatArray) -> Truth:
    """The Oracle's truth for a Shelf episode: per person, the ground-truth actor nearest at time-freeze 0.

    PANOPTIC15 joints are derived from SHELF14 (the nose is left out, NaN).
    """
    from ..skeleton import SHELF14, convert_joints
    from .episode import SKELETON

    gt15 = convert_joints(gt_points, SHELF14, SKELETON)[0]  # (T, A, 15, 3)
    T, M = ep.n_steps, ep.n_people
    truth = np.full((T, M, len(SKELETON), 3), np.nan)
    # where each person is at time-freeze 0: triangulated from every view (the association that defined them)
    from .env import triangulate_view

    start, _ = triangulate_view(ep, 0, list(range(ep.n_cameras)), "robust")
    for m in range(M):
        err = np.linalg.norm(gt15[0] - start[m][None], axis=-1)  # (A, J): NaN where an actor is absent
        n = np.isfinite(err).sum(-1)
        d = np.where(n > 0, np.where(np.isfinite(err), err, 0).sum(-1) / np.maximum(n, 1), np.nan)
        if np.isfinite(d).any():
            truth[:, m] = gt15[:, int(np.nanargmin(d))]
    return Truth(truth)


def evaluate_shelf_active(data_dir: str | Path, nets: dict[str, PolicyNet], frames: tuple[int, int] = (300, 450),
                          gt_file: str | Path | None = None, seeds: int = 5,
                          methods: Sequence[str] = SHELF_METHODS,
                          progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The methods on Shelf's real OpenPose detections of its 5 cameras, scored against the ground truth.

    Every frame of ``frames`` is a time-freeze (25 fps); the people are those the association finds in every view
    of the first frame (``polypose.active.live``). Per method: auto mode (stop when every joint is in two views, or
    after all 5 cameras) and k = 2, 3, 4 cameras per time-freeze; ``seeds`` initial cameras (seed s starts at camera
    s mod 5). Scores: Shelf PCP of actors 1-3 on the written reconstruction (BODY25 → SHELF14, never-triangulated
    joints missing), MPJPE (mm) of the nearest person with missing joints filled by the paper's rule.

    Returns ``{"methods": {m: {"auto": {error_mm, error_se, pcp, cameras, seconds_per_view}, "fixed": {"2".."4":
    {...}}}}, "frames": [a, b], "seeds", "people", "data": "shelf"}``.
    """
    from ..datasets.shelf import (
        SHELF_FIX,
        no_ground_truth,
        select_shelf_frames,
        shelf_detections,
        shelf_ground_truth,
    )
    from ..errors import MissingInputError
    from ..io.calibration import read_shelf_calibration
    from ..metrics import mpjpe, nearest_people, pcp
    from ..skeleton import BODY25, SHELF14, convert_joints
    from .live import full_reconstruction, recorded_episode

    root = Path(data_dir) / "shelf"
    first, stop = frames
    if not root.is_dir():
        raise MissingInputError("no such folder", root, SHELF_FIX)
    gt = shelf_ground_truth(root, frames, gt_file)
    if gt is None:
        raise no_ground_truth(root, frames, "pass --gt a ground truth of those frames")
    rig = read_shelf_calibration(root / "calibration_metres.json")
    dets = select_shelf_frames(shelf_detections(root, rig), gt.frames, root)
    methods = [m for m in methods if m != "actor" or "actor" in nets]
    C = len(rig)
    rows: dict[str, dict[str, list[tuple[float, float, float, float]]]] = {m: {} for m in methods}
    people = 0
    for seed in range(seeds):
        ep = recorded_episode(dets, rig, first_camera=seed % C)
        people = ep.n_people
        truth = shelf_oracle_truth(ep, gt.points_3d)
        for m in methods:
            for key, k in [("auto", None), *((str(k), k) for k in SHELF_FIXED)]:
                sel_rng = np.random.default_rng([seed, 3])  # each run its own stream, as ``_score`` gives
                selector = (PolicySelector(nets["actor"]) if m == "actor" else RandomSelector(sel_rng)
                            if m == "random" else MaxAzimSelector(sel_rng) if m == "max_azim"
                            else OracleSelector(truth))
                t0 = time.perf_counter()
                res = run_sequence(ep, selector, budget=C, fixed_cameras=k)
                dt = (time.perf_counter() - t0) / ep.n_steps
                rec = full_reconstruction(ep, res, 25.0, {})
                pred = convert_joints(rec.points_3d, BODY25, SHELF14)[0]
                near, _ = nearest_people(paper_fill(pred), gt.points_3d, rec.person_ids, actors=(0, 1, 2))
                rows[m].setdefault(key, []).append((mpjpe(near, gt.points_3d) * 1000, pcp(pred, gt.points_3d).mean,
                                                    res.mean_cameras, dt))
            if progress is not None:
                progress(f"shelf seed {seed} {m}")

    def stats(r: list[tuple[float, float, float, float]], auto: bool) -> dict[str, float]:
        a = np.array(r)
        d = {"error_mm": round(float(a[:, 0].mean()), 1),
             "error_se": round(float(a[:, 0].std(ddof=1) / np.sqrt(len(a))), 1) if len(a) > 1 else 0.0,
             "pcp": round(float(a[:, 1].mean()), 2), "cameras": round(float(a[:, 2].mean()), 2)}
        if auto:
            d["seconds_per_view"] = round(float(a[:, 3].mean()), 4)
        return d

    return {"methods": {m: {"auto": stats(r["auto"], True), "fixed": {str(k): stats(r[str(k)], False)
                                                                     for k in SHELF_FIXED}}
                        for m, r in rows.items()},
            "frames": [first, stop], "seeds": seeds, "people": people, "data": "shelf"}


def shelf_table(doc: dict[str, Any]) -> str:
    """Markdown: per method, MPJPE (PCP) in auto mode (cameras) and at 2-4 cameras."""
    lines = ["| method | auto: MPJPE mm (PCP) [cameras] | " + " | ".join(f"{k} cameras" for k in SHELF_FIXED) + " |",
             "|---|---|" + "---|" * len(SHELF_FIXED)]
    for m, r in doc["methods"].items():
        a = r["auto"]
        lines.append(f"| {m} | {a['error_mm']:.1f} ± {a['error_se']:.1f} ({a['pcp']:.1f}) [{a['cameras']:.2f}] | "
                     + " | ".join(f"{r['fixed'][str(k)]['error_mm']:.1f} ({r['fixed'][str(k)]['pcp']:.1f})"
                                  for k in SHELF_FIXED) + " |")
    return "\n".join(lines)
