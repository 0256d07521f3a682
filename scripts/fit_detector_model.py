"""Fit the shipped detector model(s) of ``polypose.sim`` to real detector errors and write them.

    python scripts/fit_detector_model.py    # → src/polypose/sim/data/{openpose_shelf,blazepose_pose2sim}.json

- ``openpose_shelf``: OpenPose BODY25 on Shelf (frames 300-449) against the projected Shelf ground truth
  (``polypose.sim.fit.fit_openpose_shelf``); needs ``../shared/data`` (or ``POLYPOSE_DATA``).
- ``blazepose_pose2sim``: polypose's BlazePose on the Pose2Sim two-person demo against the reprojection of its
  calibrated reconstruction (``fit_blazepose_pose2sim``); fetches the demo and the models from PyPI on first use.
"""

from __future__ import annotations

import json
from pathlib import Path

from polypose.datasets import find_data_dir
from polypose.sim.fit import fit_blazepose_pose2sim, fit_openpose_shelf

OUT = Path(__file__).resolve().parents[1] / "src" / "polypose" / "sim" / "data"


def main() -> None:
    """Fit and write every shipped model."""
    data = find_data_dir()
    assert data is not None
    for model, _ in (fit_openpose_shelf(data), fit_blazepose_pose2sim()):
        path = model.to_json(OUT / f"{model.name}.json")
        print(f"{path}: {json.dumps(model.counts)}")


if __name__ == "__main__":
    main()
