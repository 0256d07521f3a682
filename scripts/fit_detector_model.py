"""Fit the shipped detector model(s) of ``polypose.sim`` to real detector errors and write them.

    python scripts/fit_detector_model.py            # → src/polypose/sim/data/openpose_shelf.json

OpenPose BODY25 on Shelf (frames 300-449) against the projected Shelf ground truth: see
``polypose.sim.fit.fit_openpose_shelf``. Needs ``../shared/data`` (or ``POLYPOSE_DATA``).
"""

from __future__ import annotations

import json
from pathlib import Path

from polypose.datasets import find_data_dir
from polypose.sim.fit import fit_openpose_shelf

OUT = Path(__file__).resolve().parents[1] / "src" / "polypose" / "sim" / "data"


def main() -> None:
    """Fit and write every shipped model."""
    data = find_data_dir()
    assert data is not None
    model, _ = fit_openpose_shelf(data)
    path = model.to_json(OUT / f"{model.name}.json")
    print(f"{path}: {json.dumps(model.counts)}")


if __name__ == "__main__":
    main()
