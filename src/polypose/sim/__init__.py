"""Simulated scenes with known truth: mocap-driven people in real or synthetic rigs, occlusion, a fitted detector.

``simulate(rig, clips, scene_options, model, skeleton)`` is the whole chain: ``make_scene`` → the people in
the output joint set → ``simulate_detections`` (visibility + the detector model). ``polypose sim`` writes it as a
session folder (``polypose.sim.session``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..skeleton import BODY25, Skeleton
from .detector import DetectorModel, SimulatedDetections, shipped_model, simulate_detections
from .motion import MotionClip, load_clip
from .rigs import SimRig, named_rig
from .scene import Scene, SceneOptions, make_scene

__all__ = [
    "DetectorModel",
    "MotionClip",
    "Scene",
    "SceneOptions",
    "SimRig",
    "SimulatedDetections",
    "Simulation",
    "load_clip",
    "make_scene",
    "named_rig",
    "shipped_model",
    "simulate",
    "simulate_detections",
]


@dataclass(frozen=True, eq=False)
class Simulation:
    """A simulated session: the rig, the scene, the people in ``skeleton`` joints and their detections."""

    rig: SimRig
    scene: Scene
    skeleton: Skeleton
    people: np.ndarray  # (T, P, J, 3) m
    detections: SimulatedDetections
    model: DetectorModel


def simulate(rig: SimRig, clips: Sequence[MotionClip], options: SceneOptions | None = None,
             model: DetectorModel | None = None, skeleton: Skeleton = BODY25) -> Simulation:
    """A scene in ``rig`` and its detections by ``model`` (default: OpenPose fitted on Shelf), seeded by the options."""
    opt = options or SceneOptions()
    model = model or shipped_model()
    scene = make_scene(rig, [c if abs(c.fps - opt.fps) < 1e-6 else c.resampled(opt.fps) for c in clips], opt)
    people = scene.in_skeleton(skeleton)
    rng = np.random.default_rng([opt.seed, 1])
    dets = simulate_detections(rng, rig.rig, people, skeleton, model, heights_m=scene.heights_m)
    return Simulation(rig, scene, skeleton, people, dets, model)
