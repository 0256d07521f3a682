"""The ACTOR agents that ship in the package: ``policies/<name>.pt`` (float16 state dicts) and their manifest.

``scripts/train_policy.py`` trains them (several seeds, the pick by validation return) and writes both files; the
manifest holds each file's sha256, size, the training mix and every seed's validation return. Every load checks
the sha256, so a damaged install gives one clear error instead of a silently different agent.

Which agent a rig gets (``policy_for_rig``): ``shelf`` for rigs of at most 8 cameras when it ships, else ``dome``.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import FileFormatError, MissingInputError
from ..fetch import sha256_bytes, sha256_file
from ..io.atomic import atomic_write_bytes

POLICY_DIR = Path(__file__).resolve().parent / "policies"
MANIFEST = POLICY_DIR / "manifest.json"
SMALL_RIG_CAMERAS = 8


def manifest() -> dict[str, Any]:
    """The manifest (``{}`` when no agent ships)."""
    return json.loads(MANIFEST.read_text()) if MANIFEST.is_file() else {}


@dataclass(frozen=True)
class ShippedPolicy:
    """One shipped agent as installed: ``state`` is ``ok``, ``missing`` or ``corrupt``."""

    name: str
    path: Path
    state: str
    size_bytes: int
    info: dict[str, Any]


def shipped_status() -> list[ShippedPolicy]:
    """Every agent the manifest lists, verified by sha256."""
    out = []
    for name, info in sorted(manifest().items()):
        path = POLICY_DIR / info["file"]
        if not path.is_file():
            out.append(ShippedPolicy(name, path, "missing", 0, info))
        else:
            ok = sha256_file(path) == info["sha256"]
            out.append(ShippedPolicy(name, path, "ok" if ok else "corrupt", path.stat().st_size, info))
    return out


def shipped_policy_path(name: str) -> Path:
    """The verified file of a shipped agent."""
    info = manifest().get(name)
    if info is None:
        raise MissingInputError(f"no shipped ACTOR agent {name!r} (shipped: {sorted(manifest()) or 'none'})",
                                MANIFEST, "train one with scripts/train_policy.py, or pass --policy policy.pt")
    path = POLICY_DIR / info["file"]
    if not path.is_file():
        raise MissingInputError(f"the shipped ACTOR agent {name!r} is missing", path, "reinstall polypose")
    if sha256_file(path) != info["sha256"]:
        raise FileFormatError(f"the shipped ACTOR agent {name!r} does not match its sha256 in {MANIFEST.name}",
                              path, "reinstall polypose (the file is damaged)")
    return path


def policy_for_rig(n_cameras: int) -> str:
    """The shipped agent for a rig of ``n_cameras``: ``shelf`` for small rigs when it ships, else ``dome``."""
    if n_cameras <= SMALL_RIG_CAMERAS and "shelf" in manifest():
        return "shelf"
    return "dome"


def write_shipped(name: str, policy: Path, info: dict[str, Any]) -> Path:
    """Write a trained ``policy.pt``'s network as ``policies/<name>.pt`` (float16) and its manifest entry."""
    import torch

    doc = torch.load(policy, weights_only=False)
    state = {k: v.to(torch.float16) if v.is_floating_point() else v for k, v in doc["net"].items()}
    buf = io.BytesIO()
    torch.save({"net": state, "only_blob": bool(doc["options"]["only_blob"])}, buf)
    data = buf.getvalue()
    path = POLICY_DIR / f"{name}.pt"
    atomic_write_bytes(path, data)
    entries = manifest()
    entries[name] = {"file": path.name, "sha256": sha256_bytes(data), "size_bytes": len(data), **info}
    atomic_write_bytes(MANIFEST, (json.dumps(entries, indent=1, default=str) + "\n").encode())
    return path


def load_shipped(name: str) -> Any:
    """A shipped agent as a float32 ``PolicyNet`` in evaluation mode (sha256 verified)."""
    import torch

    from .policy import PolicyNet

    doc = torch.load(shipped_policy_path(name), weights_only=True)
    net = PolicyNet(only_blob=bool(doc["only_blob"]))
    net.load_state_dict({k: v.float() for k, v in doc["net"].items()})
    net.eval()
    return net
