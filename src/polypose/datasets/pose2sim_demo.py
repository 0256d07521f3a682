"""The Pose2Sim demo: 4 calibrated cameras, single- and two-person videos, Qualisys calibration.

Taken from the PyPI wheel ``pose2sim==0.10.49`` (BSD-3) into the user cache on first use; never committed.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

from ..fetch import cache_dir, fetch_wheel

WHEEL_NAME = "pose2sim-0.10.49-py3-none-any.whl"
WHEEL_SHA256 = "403e0dc4065898ba6a595e72a8970950310979253d60e24c2e00b16b36bf21e1"
DEMOS = ("Demo_SinglePerson", "Demo_MultiPerson")


def fetch_demo_wheel() -> Path:
    """Path to the verified pose2sim wheel in the cache, downloading it with pip when absent."""
    return fetch_wheel("pose2sim==0.10.49", WHEEL_NAME, WHEEL_SHA256)


def demo_dir(demo: str = "Demo_SinglePerson") -> Path:
    """Folder of an extracted demo (calibration/, videos/, Config.toml), extracting it on first use."""
    if demo not in DEMOS:
        raise ValueError(f"demo must be one of {DEMOS}, got {demo!r}")
    out = cache_dir() / "pose2sim_demo"
    target = out / demo
    marker = target / ".complete"
    if not marker.is_file():
        prefix = f"Pose2Sim/{demo}/"
        with zipfile.ZipFile(fetch_demo_wheel()) as zf:
            members = [m for m in zf.namelist() if m.startswith(prefix) and not m.endswith("/")]
            for m in members:
                path = target / m[len(prefix):]
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(zf.read(m))
        marker.write_text("ok\n")
    return target


def demo_calibration(demo: str = "Demo_SinglePerson") -> Path:
    """Path of the demo's Qualisys calibration ``calibration/Calib.qca.txt``."""
    return demo_dir(demo) / "calibration" / "Calib.qca.txt"
