"""Active-sequences: what an agent may see of a scene (detections per camera and time-freeze), and the truth.

An ``Episode`` holds, for T time-freezes and all C cameras of a rig, the simulated detections (PANOPTIC15, the
15 joints ACTOR reconstructs), their identities from appearance matching, and the people's appearance models
given at the sequence start. It never holds 3D truth: that lives in ``Truth``, which only evaluation and the
Oracle receive (``polypose.active.train`` refuses episodes that carry it).

Appearance (the paper's siamese VGG-19 instance features, which we do not have): each person gets a random unit
descriptor; each detection of that person is the descriptor plus Gaussian noise of ``appearance_noise`` per
dimension (false positives: a random descriptor). Detections are matched to the appearance models per view by the
Hungarian method on the descriptor distance, with a gate, as the paper does.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from ..camera import Rig
from ..conventions import FloatArray
from ..detections import Detections2D
from ..sim import SceneOptions, SimRig, make_scene
from ..sim.detector import DetectorModel, simulate_detections
from ..sim.motion import MotionClip
from ..sim.rigs import axes_meeting_point
from ..skeleton import PANOPTIC15

SKELETON = PANOPTIC15
APPEARANCE_DIM = 16


@dataclass(frozen=True, eq=False)
class RigGeometry:
    """Cameras on the viewing sphere around the capture centre.

    Attributes
    ----------
    centre_m : (3,) m, the point the cameras look at
    azimuth, elevation : (C,) rad of each camera seen from the centre (world z up)
    projections : (C, 3, 4) ``K [R | t]``
    image_size : (C, 2) px
    """

    centre_m: FloatArray
    azimuth: FloatArray
    elevation: FloatArray
    projections: FloatArray
    image_size: FloatArray

    @classmethod
    def of(cls, rig: Rig) -> RigGeometry:
        """Spherical angles of every camera around the point its optical axes meet."""
        c = axes_meeting_point(rig)
        d = rig.centers_world - c
        az = np.arctan2(d[:, 1], d[:, 0])
        el = np.arctan2(d[:, 2], np.linalg.norm(d[:, :2], axis=1))
        return cls(c, az, el, rig.projection_matrices, np.array([cam.image_size for cam in rig], float))

    def nearest(self, azimuth: float, elevation: float, exclude: list[int] | None = None) -> int:
        """The camera closest (great-circle angle) to a direction on the viewing sphere (not one of ``exclude``)."""
        cos = np.sin(elevation) * np.sin(self.elevation) + np.cos(elevation) * np.cos(self.elevation) * np.cos(
            self.azimuth - azimuth)
        if exclude and len(exclude) < len(cos):
            cos[exclude] = -np.inf
        return int(np.argmax(cos))


@dataclass(frozen=True, eq=False)
class Episode:
    """What the agent may observe of one active-sequence (no 3D truth).

    Attributes
    ----------
    keypoints : (C, T, D, J, 2) px, undistorted
    confidence : (C, T, D, J), 0 = not detected
    identity : (C, T, D) int, which appearance model each detection matched (-1: none)
    n_people : int, M, the number of appearance models given at the sequence start
    geometry : RigGeometry
    first_camera : int, the random initial view of the sequence
    """

    keypoints: FloatArray
    confidence: FloatArray
    identity: NDArray[np.int64]
    n_people: int
    geometry: RigGeometry
    first_camera: int

    @property
    def n_cameras(self) -> int:
        """C."""
        return int(self.keypoints.shape[0])

    @property
    def n_steps(self) -> int:
        """T, the time-freezes of the active-sequence."""
        return int(self.keypoints.shape[1])

    def begin(self, t: int, previous: FloatArray | None) -> None:
        """Time-freeze ``t`` starts; ``previous`` (M, J, 3) m is the fused estimate so far (NaN where none).

        Nothing to do here (identities are known); ``polypose.active.live`` matches recorded people with it.
        """

    def observe(self, camera: int, t: int) -> None:
        """The agent looks at ``camera`` in time-freeze ``t`` (recorded sessions run their detector here)."""

    def ids(self, camera: int, t: int) -> NDArray[np.int64]:
        """(D,) the person each detection slot of one view is matched to (-1: none)."""
        return self.identity[camera, t]

    def person_view(self, camera: int, t: int) -> tuple[FloatArray, FloatArray]:
        """(M, J, 2) px and (M, J) confidence of the matched people in one view (NaN / 0 where unseen)."""
        M, J = self.n_people, self.keypoints.shape[3]
        kp = np.full((M, J, 2), np.nan)
        conf = np.zeros((M, J))
        ids = self.ids(camera, t)
        for d in np.nonzero(ids >= 0)[0]:
            kp[ids[d]] = self.keypoints[camera, t, d]
            conf[ids[d]] = self.confidence[camera, t, d]
        return kp, conf


@dataclass(frozen=True, eq=False)
class Truth:
    """The 3D people of an episode, for evaluation and the Oracle only: (T, M, J, 3) m."""

    points_3d: FloatArray


def match_appearance(descriptors: FloatArray, models: FloatArray, max_distance: float) -> NDArray[np.int64]:
    """(D,) model index per detection descriptor (D, K) against models (M, K); -1 beyond ``max_distance``."""
    out = np.full(len(descriptors), -1, np.int64)
    ok = np.isfinite(descriptors).all(-1)
    if not ok.any() or len(models) == 0:
        return out
    idx = np.nonzero(ok)[0]
    cost = np.linalg.norm(descriptors[idx, None] - models[None], axis=-1)
    rows, cols = linear_sum_assignment(cost)
    keep = cost[rows, cols] <= max_distance
    out[idx[rows[keep]]] = cols[keep]
    return out


def make_episode(rng: np.random.Generator, rig: SimRig, clips: Sequence[MotionClip], n_people: int,
                 model: DetectorModel, n_steps: int = 10, fps: float = 2.0, appearance_noise: float = 0.12,
                 seed: int = 0) -> tuple[Episode, Truth]:
    """One active-sequence of ``n_steps`` time-freezes at ``fps`` (the paper samples Panoptic at 2 fps).

    Returns the episode (for the agent) and its truth (for evaluation and the Oracle only; training uses
    ``training_episode``, which drops it).
    """
    scene = make_scene(rig, [c.resampled(fps) if abs(c.fps - fps) > 1e-6 else c for c in clips],
                       SceneOptions(n_people=n_people, duration_s=n_steps / fps, fps=fps, seed=seed))
    return episode_from_people(rng, rig.rig, scene.in_skeleton(SKELETON)[:n_steps], model, appearance_noise,
                               scene.heights_m)


def episode_from_people(rng: np.random.Generator, rig: Rig, people: FloatArray, model: DetectorModel,
                        appearance_noise: float = 0.12, heights_m: FloatArray | None = None) -> tuple[Episode, Truth]:
    """An episode of given 3D people (T, M, J, 3) m (PANOPTIC15) seen by the simulated detector in ``rig``."""
    n_people = people.shape[1]
    sim = simulate_detections(rng, rig, people, SKELETON, model, heights_m=heights_m)
    d = sim.detections
    C = d.confidence.shape[0]
    kp = rig.undistort_points(d.keypoints.reshape(C, -1, 2)).reshape(d.keypoints.shape)
    identity = _identities(rng, sim.person, d.confidence, n_people, appearance_noise)
    ep = Episode(kp, d.confidence, identity, n_people, RigGeometry.of(rig), int(rng.integers(C)))
    return ep, Truth(people)


def _identities(rng: np.random.Generator, person: NDArray[np.int64], confidence: FloatArray, n_people: int,
                appearance_noise: float) -> NDArray[np.int64]:
    """(C, T, D) appearance-model index of every detection: simulated descriptors matched per view."""
    C, T, D = person.shape
    models = rng.normal(size=(n_people, APPEARANCE_DIM))
    models /= np.linalg.norm(models, axis=1, keepdims=True)
    desc = np.where((person >= 0)[..., None], models[np.maximum(person, 0)],
                    rng.normal(size=(C, T, D, APPEARANCE_DIM)) / np.sqrt(APPEARANCE_DIM))
    desc = desc + rng.normal(0.0, appearance_noise, desc.shape)
    desc[~(confidence > 0).any(-1)] = np.nan
    return np.stack([np.stack([match_appearance(desc[c, t], models, 0.9) for t in range(T)]) for c in range(C)])

def training_episode(rng: np.random.Generator, rig: SimRig, clips: Sequence[MotionClip], n_people: int,
                     model: DetectorModel, n_steps: int = 10, seed: int = 0, fps: float = 2.0) -> Episode:
    """An episode for training: the truth is dropped here, before any training code can see it."""
    return make_episode(rng, rig, clips, n_people, model, n_steps, fps, seed=seed)[0]


def episode_from_detections(rng: np.random.Generator, detections: Detections2D, rig: Rig,
                            person: NDArray[np.int64], n_people: int, appearance_noise: float = 0.12) -> Episode:
    """An episode over recorded detections (e.g. a session written by ``polypose sim``) in their rig.

    ``person`` (C, T, D) says which person each detection slot shows (-1: none), as the appearance models of the
    sequence start would; descriptors and matching are then simulated as in ``episode_from_people``. Joints are
    converted to PANOPTIC15 by name.
    """
    from ..skeleton import convert_joints

    kp2d, conf = convert_joints(detections.keypoints, detections.skeleton, SKELETON, detections.confidence)
    C = conf.shape[0]
    kp = rig.undistort_points(kp2d.reshape(C, -1, 2)).reshape(kp2d.shape)
    identity = _identities(rng, person, conf, n_people, appearance_noise)
    return Episode(kp, conf, identity, n_people, RigGeometry.of(rig), int(rng.integers(C)))
