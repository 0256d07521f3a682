"""The Pose2Sim demo: 4 calibrated cameras, single- and two-person videos, Qualisys calibration.

Taken from the PyPI wheel ``pose2sim==0.10.49`` (BSD-3) into the user cache on first use; never committed.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from ..fetch import cache_dir, extract_from_wheel, fetch_wheel, verify_manifest
from ..io.calibration import read_calibration, write_toml_calibration

WHEEL_NAME = "pose2sim-0.10.49-py3-none-any.whl"
WHEEL_SHA256 = "403e0dc4065898ba6a595e72a8970950310979253d60e24c2e00b16b36bf21e1"
DEMOS = ("Demo_SinglePerson", "Demo_MultiPerson")


def fetch_demo_wheel() -> Path:
    """Path to the verified pose2sim wheel in the cache, downloading it with pip when absent."""
    return fetch_wheel("pose2sim==0.10.49", WHEEL_NAME, WHEEL_SHA256)


def demo_dir(demo: str = "Demo_SinglePerson") -> Path:
    """The demo as a polypose session, extracting it on first use.

    Layout: ``videos/cam01.mp4 ... cam04.mp4``, ``calibration/Calib.qca.txt`` (Qualisys, as shipped),
    ``calibration.toml`` (the same cameras converted), ``Config.toml`` (Pose2Sim's), ``manifest.sha256``.
    """
    if demo not in DEMOS:
        raise ValueError(f"demo must be one of {DEMOS}, got {demo!r}")
    target = cache_dir() / "pose2sim_demo" / demo
    if not (target / "manifest.sha256").is_file():
        _extract(demo, target)
    return target


def _extract(demo: str, target: Path) -> None:
    extract_from_wheel(fetch_demo_wheel(), f"Pose2Sim/{demo}/", target, finish=_convert_calibration)


def _convert_calibration(target: Path) -> None:
    rig = read_calibration(target / "calibration" / "Calib.qca.txt")
    write_toml_calibration(rig, target / "calibration.toml")


def verify_demo(demo: str = "Demo_SinglePerson") -> list[str]:
    """Files of the extracted demo whose sha256 no longer matches the manifest (empty list = intact)."""
    return verify_manifest(demo_dir(demo))


def repair_demo(demo: str = "Demo_SinglePerson") -> list[str]:
    """Extract the demo again from its (sha256-checked) wheel if any file differs from the manifest.

    Returns the files that differed (empty: nothing was touched).
    """
    bad = verify_demo(demo)
    if bad:
        target = demo_dir(demo)
        shutil.rmtree(target)
        _extract(demo, target)
    return bad


def demo_calibration(demo: str = "Demo_SinglePerson") -> Path:
    """Path of the demo's Qualisys calibration ``calibration/Calib.qca.txt``."""
    return demo_dir(demo) / "calibration" / "Calib.qca.txt"
