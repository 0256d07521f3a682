"""Train / validation / test scenes for ACTOR, with no overlap: they are built from disjoint sets of mocap clips.

The paper splits 20 Panoptic scenes 10 / 4 / 6; we split the CMU clips of ``../shared/data/mocap`` the same way —
train: 01_01, 02_01-02_04, 03_01, 131_01; validation: 02_05, 131_02; test: 02_09, 03_02, 11_01, 131_03 — and
place 3-6 people (multi) or 1 person (single) per scene in the Panoptic dome's 31 HD cameras, 10 time-freezes at
2 fps per active-sequence. Seeds are disjoint too (train from 0, validation from 10⁶, test from 2·10⁶).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..sim import SimRig, named_rig, shipped_model
from ..sim.detector import DetectorModel
from ..sim.motion import MotionClip
from ..sim.scene import default_clip_paths, load_clips
from .episode import Episode, Truth, make_episode, training_episode

SPLITS = {
    "train": ("01_01", "02_01", "02_02", "02_03", "02_04", "03_01", "131_01"),
    "val": ("02_05", "131_02"),
    "test": ("02_09", "03_02", "11_01", "131_03"),
}
SEED_BASE = {"train": 0, "val": 1_000_000, "test": 2_000_000}
MULTI = (3, 6)


@dataclass(frozen=True, eq=False)
class SceneSource:
    """Everything needed to build episodes of one split."""

    rig: SimRig
    clips: dict[str, list[MotionClip]]
    model: DetectorModel
    fps: float = 2.0  # time-freezes per second

    @classmethod
    def load(cls, data_dir: Path, rig: str = "panoptic", model: str = "openpose_shelf", fps: float = 2.0
             ) -> SceneSource:
        """Clips of every split (resampled to ``fps``: the paper's 2, or a video's rate), the rig, the detector."""
        paths = {p.stem: p for p in default_clip_paths(data_dir)}
        clips = {}
        for split, names in SPLITS.items():
            missing = [n for n in names if n not in paths]
            if missing:
                raise ValueError(f"mocap clips {missing} of the {split} split are missing from {data_dir / 'mocap'}")
            clips[split] = load_clips([paths[n] for n in names], fps)
        return cls(named_rig(rig, data_dir), clips, shipped_model(model), fps)

    def n_people(self, rng: np.random.Generator, kind: str) -> int:
        """3-6 for multi-person scenes, 1 for single."""
        return 1 if kind == "single" else int(rng.integers(MULTI[0], MULTI[1] + 1))

    def training(self, rng: np.random.Generator, index: int, single_fraction: float = 0.25) -> Episode:
        """Training episode ``index`` (truth dropped): multi-person, a quarter of them single-person."""
        kind = "single" if rng.random() < single_fraction else "multi"
        return training_episode(rng, self.rig, self.clips["train"], self.n_people(rng, kind), self.model,
                                seed=SEED_BASE["train"] + index, fps=self.fps)

    def evaluation(self, split: str, kind: str, index: int, seed: int = 0) -> tuple[Episode, Truth]:
        """Scene ``index`` of a split with its truth.

        ``seed`` changes the detector noise and the initial camera, not the scene.
        """
        scene_rng = np.random.default_rng([SEED_BASE[split] + index, 7])
        rng = np.random.default_rng([SEED_BASE[split] + index, seed, 11])
        return make_episode(rng, self.rig, self.clips[split], self.n_people(scene_rng, kind), self.model,
                            fps=self.fps, seed=SEED_BASE[split] + index)


def panoptic_episodes(gt_dir: Path, calibration: Path, model: DetectorModel | None = None, steps: int = 10
                      ) -> tuple[int, Callable[[str, int, int], tuple[Episode, Truth]]]:
    """Episodes built from Panoptic ground-truth frames (``hdPose3d_stage1_coco19``) in that calibration's HD rig.

    The real people (their PANOPTIC15 joints) replace the mocap scene; the simulated detector sees them. Consecutive
    runs of ``steps`` frames make the active-sequences. Returns (number of sequences, episodes(kind, index, seed));
    ``kind`` is ignored (the frames decide how many people there are).
    """
    from ..datasets.panoptic import read_panoptic_poses
    from ..sim.rigs import panoptic_dome
    from ..skeleton import PANOPTIC19, convert_joints
    from .episode import SKELETON, episode_from_people

    poses = read_panoptic_poses(gt_dir)
    people = convert_joints(poses.points_3d, PANOPTIC19, SKELETON)[0]
    rig = panoptic_dome(calibration)
    detector = model or shipped_model()
    n = max(len(people) // steps, 1)

    def get(kind: str, index: int, seed: int) -> tuple[Episode, Truth]:
        chunk = people[index * steps:(index + 1) * steps]
        rng = np.random.default_rng([SEED_BASE["test"] + 500 + index, seed, 13])
        return episode_from_people(rng, rig.rig, chunk, detector)

    return n, get


def training_source(data_dir: str | Path, rig: str = "panoptic") -> Callable[[np.random.Generator, int], Episode]:
    """The training episode source of a data folder and rig (picklable by reference: what each worker loads)."""
    return SceneSource.load(Path(data_dir), rig).training
