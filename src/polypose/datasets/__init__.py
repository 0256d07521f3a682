"""Loaders for the public data polypose is tested on: Shelf, Campus, CMU Panoptic, the Pose2Sim demo.

The data is not ours and never ships with polypose. :func:`find_data_dir` locates a folder laid out as
``shelf/``, ``campus/``, ``panoptic/``, ``mocap/``: ``$POLYPOSE_DATA`` if set, else ``../shared/data``
from the working directory or from the source checkout.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import MissingInputError

__all__ = ["find_data_dir"]


def find_data_dir(required: bool = True) -> Path | None:
    """The data folder, or None (``required=False``) / MissingInputError when there is none."""
    candidates = []
    if os.environ.get("POLYPOSE_DATA"):
        candidates.append(Path(os.environ["POLYPOSE_DATA"]))
    candidates.append(Path.cwd() / ".." / "shared" / "data")
    candidates.append(Path(__file__).resolve().parents[3] / ".." / "shared" / "data")
    for cand in candidates:
        if (cand / "shelf").is_dir() or (cand / "panoptic").is_dir():
            return cand.resolve()
    if required:
        raise MissingInputError("no data folder found", candidates[0],
                                "set POLYPOSE_DATA to a folder holding shelf/, campus/, panoptic/")
    return None
