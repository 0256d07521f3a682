from __future__ import annotations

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


@pytest.fixture(scope="session")
def pose2sim_demo() -> Path:
    from polypose.datasets.pose2sim_demo import demo_dir
    from polypose.errors import PolyposeError

    try:
        return demo_dir("Demo_SinglePerson")
    except PolyposeError as exc:
        pytest.skip(f"Pose2Sim demo unavailable: {exc}")


@pytest.fixture(scope="session")
def pose2sim_multi() -> Path:
    from polypose.datasets.pose2sim_demo import demo_dir
    from polypose.errors import PolyposeError

    try:
        return demo_dir("Demo_MultiPerson")
    except PolyposeError as exc:
        pytest.skip(f"Pose2Sim demo unavailable: {exc}")


@pytest.fixture(scope="session")
def blazepose_models():
    """The two BlazePose models, fetched from the mediapipe wheel on PyPI on first use."""
    from polypose.detect.blazepose import BlazePoseModels
    from polypose.errors import PolyposeError

    try:
        return BlazePoseModels()
    except PolyposeError as exc:
        pytest.skip(f"BlazePose models unavailable: {exc}")
