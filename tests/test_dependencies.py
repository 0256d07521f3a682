"""Dependency hygiene (issue 11, part 6): the pins, the hash lock and the installed environment agree, and nothing in
polypose fetches from anywhere but the package registry (models: a sha256-pinned PyPI wheel, polypose.fetch).

The environment itself is built from scratch by `make` on every fresh clone (CI), with ``--require-hashes``."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import sysconfig
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK_LINE = re.compile(r"^(?P<name>[A-Za-z0-9._-]+)==(?P<version>\S+) \\\n    --hash=sha256:(?P<sha>[0-9a-f]{64})$",
                       re.M)


def _lock(name: str) -> dict[str, str]:
    text = (ROOT / name).read_text()
    entries = {canonicalize_name(m["name"]): m["version"] for m in LOCK_LINE.finditer(text)}
    body = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    assert len(body) == 2 * len(entries), f"{name}: every entry is 'name==version \\' + one sha256 line"
    return entries


def test_every_pin_is_locked_at_its_version_with_a_hash():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = [Requirement(r) for r in project["dependencies"] + project["optional-dependencies"]["dev"]]
    lock = _lock("requirements.lock")
    assert len(lock) > len(pins)  # the transitive dependencies are locked too
    for req in pins:
        assert len(req.specifier) == 1 and next(iter(req.specifier)).operator == "==", f"{req} is not pinned"
        name = canonicalize_name(req.name)
        assert name in lock, f"{req.name} is pinned in pyproject.toml but not in requirements.lock (make lock)"
        assert req.specifier.contains(lock[name], prereleases=True), f"{req}: lock has {lock[name]} (make lock)"


def test_the_installed_environment_is_the_lock():
    want = _lock("requirements.lock") | _lock("requirements-bootstrap.lock")
    # the environment's own site-packages (Ray puts its vendored colorama on sys.path when imported)
    where = sorted({sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]})
    have = {canonicalize_name(d.metadata["Name"]): d.version for d in metadata.distributions(path=where)}
    have.pop("polypose")
    assert {k: v for k, v in have.items() if want.get(k) != v} == {}, "installed but not at the locked version"
    assert sorted(set(want) - set(have)) == [], "locked but not installed"


def test_pip_check_finds_only_the_deliberately_missing():
    out = subprocess.run([sys.executable, "-m", "pip", "check"], capture_output=True, text=True).stdout
    problems = [ln for ln in out.splitlines() if ln.strip() and "No broken requirements" not in ln]
    # aniposelib (one test reads our TOML with it) is installed without its jax and opencv-contrib pins
    assert [p for p in problems if not p.startswith("aniposelib ")] == []


NETWORK_MODULES = {"urllib.request", "http.client", "requests", "httpx", "urllib3", "aiohttp", "socket",
                   "ftplib", "huggingface_hub", "torch.hub", "gdown", "wget"}


def test_no_code_downloads_from_anywhere_but_the_registry():
    """No module of polypose imports a network client; the one download is `pip download` in polypose.fetch."""
    offenders, pip_calls = [], []
    for path in sorted((ROOT / "src" / "polypose").rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            offenders += [f"{path.relative_to(ROOT)}: {n}" for n in names if n in NETWORK_MODULES]
            if isinstance(node, ast.Constant) and node.value == "download":
                pip_calls.append(path.relative_to(ROOT).as_posix())
    # the editor's server binds its own port to check it is free before it starts (no client, nothing sent)
    offenders.remove("src/polypose/app/server.py: socket")
    # batch checks that the user's own Ray head answers before ray.init waits on it forever (connect, nothing sent)
    offenders.remove("src/polypose/batch.py: socket")
    assert offenders == []
    assert pip_calls == ["src/polypose/fetch.py"]


@pytest.mark.network
def test_a_downloaded_wheel_with_another_hash_is_refused(tmp_path, monkeypatch):

    from polypose.errors import FileFormatError
    from polypose.fetch import fetch_wheel

    monkeypatch.setenv("POLYPOSE_CACHE", str(tmp_path))
    with pytest.raises(FileFormatError, match="expected 0000"):
        fetch_wheel("tomli-w==1.2.0", "tomli_w-1.2.0-py3-none-any.whl", "0" * 64)
    assert not (tmp_path / "wheels" / "tomli_w-1.2.0-py3-none-any.whl").exists()  # nothing kept under its name
