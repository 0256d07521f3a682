"""Scenes: 1-8 mocap-driven people placed in a rig's floor region, seeded and reproducible.

Each person plays a clip (chosen at random) from a random start, back and forth when the scene outlasts the clip
(ping-pong keeps the motion continuous), scaled to a stature drawn from a height distribution (default adult
mean 1.70 m, sd 0.09 m), turned to a random heading and moved so that the middle of its path lies at a random
point of the region, with the whole path inside the region and at least ``min_separation_m`` from everyone
else's path at every instant (rejection sampling; a clip that travels farther than the region is wide keeps the
placement with most of its path inside). With ``interaction``, people are placed in pairs facing each other at
``conversation_distance_m``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..conventions import FloatArray
from ..skeleton import Skeleton, convert_joints
from .motion import MOCAP, MotionClip, load_clip
from .rigs import SimRig


@dataclass(frozen=True)
class SceneOptions:
    """How to build a scene.

    Attributes
    ----------
    n_people : int
        1-8.
    duration_s, fps : float
        Length and rate of the time-freezes.
    height_mean_m, height_sd_m : float
        Stature distribution (clipped to 1.45-2.05 m).
    min_separation_m : float
        Smallest distance between two people's pelvises at any instant.
    interaction : bool
        Place people in facing pairs at ``conversation_distance_m`` (pelvis to pelvis).
    conversation_distance_m : float
    keep_in_region : bool
        Keep every person's whole pelvis path inside the rig's region (when some placement of its clip does).
    seed : int
    """

    n_people: int = 3
    duration_s: float = 4.0
    fps: float = 25.0
    height_mean_m: float = 1.70
    height_sd_m: float = 0.09
    min_separation_m: float = 0.7
    interaction: bool = False
    conversation_distance_m: float = 1.2
    keep_in_region: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.n_people <= 8:
            raise ValueError(f"n_people must be 1-8, got {self.n_people}")
        if self.duration_s <= 0 or self.fps <= 0:
            raise ValueError(f"duration_s and fps must be positive, got {self.duration_s}, {self.fps}")


@dataclass(frozen=True, eq=False)
class Scene:
    """People over time.

    Attributes
    ----------
    points : (T, P, J, 3) m
        ``MOCAP`` joints, world z up.
    fps : float
    heights_m : (P,) statures
    clips : tuple of str, per person
    start_s : (P,) where in its clip each person starts
    """

    points: FloatArray
    fps: float
    heights_m: FloatArray
    clips: tuple[str, ...]
    start_s: FloatArray
    options: SceneOptions = field(default_factory=SceneOptions)

    @property
    def n_frames(self) -> int:
        """T."""
        return int(self.points.shape[0])

    def in_skeleton(self, skeleton: Skeleton) -> FloatArray:
        """(T, P, J', 3) m in another joint set."""
        return convert_joints(self.points, MOCAP, skeleton)[0]

    def time_freezes(self, skeleton: Skeleton | None = None) -> Iterator[FloatArray]:
        """The scene one instant at a time: (P, J, 3) m."""
        pts = self.points if skeleton is None else self.in_skeleton(skeleton)
        yield from pts


def load_clips(paths: Sequence[str | Path], fps: float) -> list[MotionClip]:
    """Read mocap files and resample them to ``fps``."""
    return [load_clip(p).resampled(fps) for p in paths]


def default_clip_paths(data_dir: Path) -> list[Path]:
    """Every clip of ``mocap/`` in the data folder (ASF/AMC preferred where both formats hold the same capture)."""
    amc = sorted((data_dir / "mocap" / "cmu_asfamc").glob("*.amc"))
    bvh = [p for p in sorted((data_dir / "mocap" / "cmu_bvh").glob("*.bvh")) if not any(a.stem == p.stem for a in amc)]
    return amc + bvh


def _stature_m(points: FloatArray) -> float:
    """Standing height of a clip: median over frames of head top above the lowest foot joint, + 8 cm of foot."""
    feet = [MOCAP.index(n) for n in ("left_ankle", "right_ankle", "left_big_toe", "right_big_toe")]
    top = points[:, MOCAP.index("head_top"), 2] - points[:, feet, 2].min(-1)
    return float(np.median(top)) + 0.08


def _play(clip: MotionClip, start: int, n: int) -> FloatArray:
    """(n, J, 3) frames from ``start`` on, back and forth over the clip."""
    period = max(2 * clip.n_frames - 2, 1)
    k = (start + np.arange(n)) % period
    idx = np.where(k < clip.n_frames, k, period - k)
    return clip.points[idx]


def _rotz(yaw: float) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _facing_yaw(points: FloatArray) -> float:
    """Heading (rad, of the forward direction in the xy plane) at the first frame: up × (left hip - right hip)."""
    left = points[0, MOCAP.index("left_hip")] - points[0, MOCAP.index("right_hip")]
    fwd = np.cross(left, [0.0, 0.0, 1.0])
    return float(np.arctan2(fwd[1], fwd[0]))


def make_scene(rig: SimRig, clips: Sequence[MotionClip], options: SceneOptions | None = None) -> Scene:
    """Place ``options.n_people`` people playing ``clips`` (at ``options.fps``) in the rig's region."""
    opt = options or SceneOptions()
    if not clips:
        raise ValueError("make_scene needs at least one motion clip")
    if any(abs(c.fps - opt.fps) > 1e-6 for c in clips):
        raise ValueError(f"resample the clips to the scene's {opt.fps} fps first (MotionClip.resampled)")
    rng = np.random.default_rng(opt.seed)
    T = max(round(opt.duration_s * opt.fps), 1)
    people: list[FloatArray] = []
    heights: list[float] = []
    names: list[str] = []
    starts: list[float] = []
    for i in range(opt.n_people):
        clip = clips[int(rng.integers(len(clips)))]
        start = int(rng.integers(clip.n_frames))
        local = _play(clip, start, T)
        height = float(np.clip(rng.normal(opt.height_mean_m, opt.height_sd_m), 1.45, 2.05))
        local = _normalised(local, height / _stature_m(clip.points))
        partner = people[-1] if opt.interaction and i % 2 else None
        placed = _place(rng, rig, local, people[:-1] if partner is not None else people, opt, partner)
        if partner is not None:
            people[-1] = _turn_to_face(partner, placed[0, MOCAP.index("pelvis"), :2])
        people.append(placed)
        heights.append(height)
        names.append(clip.name)
        starts.append(start / clip.fps)
    return Scene(np.stack(people, axis=1), opt.fps, np.array(heights), tuple(names), np.array(starts), opt)


def _normalised(points: FloatArray, scale: float) -> FloatArray:
    """Scaled about the path's middle, feet on z = 0, path middle at the origin."""
    pelvis = points[:, MOCAP.index("pelvis")]
    mid = np.array([*np.median(pelvis[:, :2], axis=0), 0.0])
    out = (points - mid) * scale
    feet = [MOCAP.index(n) for n in ("left_ankle", "right_ankle", "left_big_toe", "right_big_toe")]
    out[..., 2] -= np.percentile(out[:, feet, 2].min(-1), 5)  # the clip's floor to z = 0
    return out


def _turn_to_face(person: FloatArray, target_xy: FloatArray) -> FloatArray:
    """The person turned about its first-frame pelvis so that it faces ``target_xy`` at the first frame."""
    pivot = person[0, MOCAP.index("pelvis")] * np.array([1.0, 1.0, 0.0])
    d = target_xy - pivot[:2]
    R = _rotz(float(np.arctan2(d[1], d[0])) - _facing_yaw(person))
    return (person - pivot) @ R.T + pivot


def _place(rng: np.random.Generator, rig: SimRig, local: FloatArray, others: list[FloatArray], opt: SceneOptions,
           partner: FloatArray | None) -> FloatArray:
    """Heading and position for one person.

    The first of 400 draws whose pelvis path stays in the region (``opt.keep_in_region``) and keeps the separation;
    else the separated draw with the most of its path inside (else the one with the widest gap).
    """
    pel = MOCAP.index("pelvis")
    best, best_score = local, (False, -np.inf, -np.inf)
    for _ in range(400):
        if partner is not None:  # face the partner from the conversation distance
            to = rng.uniform(-np.pi, np.pi)
            pos = partner[0, pel, :2] + opt.conversation_distance_m * np.array([np.cos(to), np.sin(to)])
            yaw = (to + np.pi) - _facing_yaw(local)
            R = _rotz(yaw)
            cand = local @ R.T
            cand += np.array([*(pos - cand[0, pel, :2]), 0.0])
        else:
            R = _rotz(rng.uniform(-np.pi, np.pi))
            pos = rig.centre_xy_m + rng.uniform(-rig.half_extent_m, rig.half_extent_m)
            cand = local @ R.T + np.array([pos[0], pos[1], 0.0])
        cand[..., 2] += rig.floor_z_m
        gap = min((float(np.min(np.linalg.norm(cand[:, pel, :2] - o[:, pel, :2], axis=-1))) for o in others),
                  default=np.inf)
        inside = float(np.mean(np.all(np.abs(cand[:, pel, :2] - rig.centre_xy_m) <= rig.half_extent_m, axis=-1))) \
            if opt.keep_in_region else 1.0
        if gap >= opt.min_separation_m and inside == 1.0:
            return cand
        score = (gap >= opt.min_separation_m, inside, gap)  # people never overlap; the region gives way first
        if score > best_score:
            best, best_score = cand, score
    return best
