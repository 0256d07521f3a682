from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from polypose.datasets import find_data_dir


@pytest.fixture(scope="session")
def data_dir() -> Path:
    found = find_data_dir(required=False)
    if found is None:
        pytest.skip("../shared/data is absent (set POLYPOSE_DATA to run the real-data checks)")
    return found


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def _demo(name: str) -> Path:
    from polypose.datasets.pose2sim_demo import demo_dir
    from polypose.errors import PolyposeError

    try:
        return demo_dir(name)
    except PolyposeError as exc:
        pytest.skip(f"Pose2Sim demo unavailable: {exc}")


@pytest.fixture(scope="session")
def pose2sim_demo() -> Path:
    return _demo("Demo_SinglePerson")


@pytest.fixture(scope="session")
def pose2sim_multi() -> Path:
    return _demo("Demo_MultiPerson")


def link_session(demo: Path, root: Path, cameras=("cam01", "cam02", "cam03", "cam04"), calibration=True) -> Path:
    """A session at ``root`` whose videos are symlinks to the demo's (and a copy of its calibration)."""
    (root / "videos").mkdir(parents=True, exist_ok=True)
    for cam in cameras:
        os.symlink(demo / "videos" / f"{cam}.mp4", root / "videos" / f"{cam}.mp4")
    if calibration:
        shutil.copy(demo / "calibration.toml", root / "calibration.toml")
    return root


@pytest.fixture(scope="session")
def blazepose_models():
    """The two BlazePose models, fetched from the mediapipe wheel on PyPI on first use."""
    from polypose.detect.blazepose import BlazePoseModels
    from polypose.errors import PolyposeError

    try:
        return BlazePoseModels()
    except PolyposeError as exc:
        pytest.skip(f"BlazePose models unavailable: {exc}")
