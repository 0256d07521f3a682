"""The Pose2Sim demo: 4 calibrated cameras, single- and two-person videos, Qualisys calibration.

Taken from the PyPI wheel ``pose2sim==0.10.49`` (BSD-3) into the user cache on first use; never committed.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from ..errors import FileFormatError, MissingInputError

WHEEL_NAME = "pose2sim-0.10.49-py3-none-any.whl"
WHEEL_SHA256 = "403e0dc4065898ba6a595e72a8970950310979253d60e24c2e00b16b36bf21e1"
DEMOS = ("Demo_SinglePerson", "Demo_MultiPerson")


def cache_dir() -> Path:
    """``$POLYPOSE_CACHE`` or ``~/.cache/polypose``."""
    return Path(os.environ.get("POLYPOSE_CACHE") or Path.home() / ".cache" / "polypose")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fetch_wheel() -> Path:
    """Path to the verified pose2sim wheel in the cache, downloading it with pip when absent."""
    dest = cache_dir() / "wheels" / WHEEL_NAME
    if dest.is_file() and _sha256(dest) == WHEEL_SHA256:
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", "-d", tmp, "pose2sim==0.10.49"]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        got = Path(tmp) / WHEEL_NAME
        if proc.returncode != 0 or not got.is_file():
            raise MissingInputError("could not download pose2sim==0.10.49 with pip", dest,
                                    f"put {WHEEL_NAME} there by hand (pip said: {proc.stderr.strip()[-200:]})")
        if _sha256(got) != WHEEL_SHA256:
            raise FileFormatError("downloaded wheel has the wrong sha256", got, "the registry served another file")
        got.replace(dest)
    return dest


def demo_dir(demo: str = "Demo_SinglePerson") -> Path:
    """Folder of an extracted demo (calibration/, videos/, Config.toml), extracting it on first use."""
    if demo not in DEMOS:
        raise ValueError(f"demo must be one of {DEMOS}, got {demo!r}")
    out = cache_dir() / "pose2sim_demo"
    target = out / demo
    marker = target / ".complete"
    if not marker.is_file():
        prefix = f"Pose2Sim/{demo}/"
        with zipfile.ZipFile(fetch_wheel()) as zf:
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
