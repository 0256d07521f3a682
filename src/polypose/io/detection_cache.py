"""The detection cache: per camera, detections stored in chunks of frames, resumable and crash-safe.

Layout (inside a session, see :mod:`polypose.io.video`)::

    detections/<camera>/<source sha256[:16]>-<options sha256[:10]>/
        meta.json                       source file, its full sha256, the detector options string, polypose version
        frames_000000_000049.npz        one chunk: the frames it holds, written atomically (temp file + rename)

A chunk ``.npz`` holds, for its n frames and P person slots (padded):
``frames`` (n,) int64, ``keypoints`` (n, P, 33, 2) float32 px (NaN padding), ``visibility`` (n, P, 33) float32,
``presence`` (n, P) float32 (0 padding), ``track_id`` (n, P) int64 (-1 padding), ``world_m`` (n, P, 33, 3) float32,
``roi`` (n, P, 4) float32 (centre x, y px, side px, angle rad; continuous image coordinates), ``appearance``
(n, P, 9, 28) float32 (part colour histograms, ``polypose.match.appearance``) and, when masks were asked for,
``masks`` (n, P, 256, 256) uint8 (the crop of ``roi``). Beside each chunk, ``tracker_after_<last frame>.json``
holds the tracker's state after its last frame (the tracks' next ROIs, ids, ages), so a resumed run continues them.

The key covers the source's content and every option that changes the output, so editing a video or changing
an option starts a new folder; an interrupted run keeps its finished chunks and redoes only the missing frames.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .. import __version__
from ..errors import FileFormatError
from ..fetch import sha256_bytes, sha256_file
from .atomic import atomic_write, atomic_write_bytes

CHUNK_ARRAYS = ("frames", "keypoints", "visibility", "presence", "track_id", "world_m", "roi", "appearance")


def source_hash(path: Path) -> str:
    """sha256 of a video file, or of an image folder's file names and contents."""
    if path.is_file():
        return sha256_file(path)
    parts = []
    for p in sorted(q for q in path.iterdir() if q.is_file()):
        parts.append(p.name.encode() + b"\0" + sha256_file(p).encode())
    return sha256_bytes(b"\n".join(parts))


@dataclass(frozen=True)
class CacheKey:
    """Where one camera's detections for one source and one set of options live."""

    folder: Path

    @classmethod
    def for_source(cls, detections_dir: Path, camera: str, source_path: Path, options_key: str) -> CacheKey:
        """The folder for this camera, source content and options string; writes ``meta.json`` when new."""
        digest = source_hash(source_path)
        folder = detections_dir / camera / f"{digest[:16]}-{sha256_bytes(options_key.encode())[:10]}"
        if not (folder / "meta.json").is_file():
            folder.mkdir(parents=True, exist_ok=True)
            meta = {"source": source_path.name, "source_sha256": digest, "options": options_key,
                    "polypose": __version__}
            atomic_write_bytes(folder / "meta.json", json.dumps(meta, indent=1).encode())
        return cls(folder)

    def chunk_files(self) -> list[Path]:
        """Finished chunks, in name (= frame) order."""
        return sorted(self.folder.glob("frames_*.npz"))

    def done_frames(self) -> set[int]:
        """Frame numbers already stored."""
        done: set[int] = set()
        for f in self.chunk_files():
            with np.load(f) as z:
                done.update(int(v) for v in z["frames"])
        return done

    def write_chunk(self, arrays: dict[str, NDArray[np.generic]]) -> Path:
        """Store one chunk atomically; ``arrays`` has the keys of the module docstring."""
        missing = [k for k in CHUNK_ARRAYS if k not in arrays]
        if missing:
            raise ValueError(f"chunk lacks {missing}")
        frames = arrays["frames"]
        path = self.folder / f"frames_{int(frames[0]):06d}_{int(frames[-1]):06d}.npz"
        return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))  # type: ignore[arg-type]

    def write_tracker_state(self, last_frame: int, state: dict[str, object]) -> Path:
        """Store the detector's tracking state after ``last_frame``.

        Written before that chunk, so a chunk that exists has its state.
        """
        return atomic_write_bytes(self.folder / f"tracker_after_{last_frame:06d}.json", json.dumps(state).encode())

    def tracker_state_after(self, frame: int) -> dict[str, object] | None:
        """The tracking state stored after ``frame``, None when there is none (older caches, or not a chunk end)."""
        p = self.folder / f"tracker_after_{frame:06d}.json"
        try:
            return dict(json.loads(p.read_text())) if p.is_file() else None
        except (OSError, ValueError):
            return None  # unreadable: tracking restarts, as it did before states were kept

    def load(self) -> dict[str, NDArray[np.generic]]:
        """All chunks merged and sorted by frame; person slots padded to the widest chunk."""
        chunks = []
        for f in self.chunk_files():
            try:
                with np.load(f) as z:
                    chunks.append({k: z[k] for k in z.files})
            except (OSError, ValueError) as exc:
                raise FileFormatError(f"unreadable cache chunk ({exc})", f, "delete the file; it will be redone") \
                    from exc
        return merge_chunks(chunks)


def merge_chunks(chunks: list[dict[str, NDArray[np.generic]]]) -> dict[str, NDArray[np.generic]]:
    """Concatenate chunks along frames, padding person slots; frames sorted, a repeated frame kept once."""
    if not chunks:
        return {}
    P = max(c["track_id"].shape[1] for c in chunks)
    with_masks = all("masks" in c for c in chunks)
    out: dict[str, list[NDArray[np.generic]]] = {}
    for c in chunks:
        for k, v in c.items():
            if k == "masks" and not with_masks:
                continue
            if k != "frames" and v.shape[1] < P:
                v = np.concatenate([v, np.full((v.shape[0], P - v.shape[1], *v.shape[2:]), _pad(k), v.dtype)], 1)
            out.setdefault(k, []).append(v)
    merged = {k: np.concatenate(v) for k, v in out.items()}
    _, first = np.unique(merged["frames"], return_index=True)
    return {k: v[first] for k, v in merged.items()}


def _pad(key: str) -> float:
    return {"track_id": -1, "presence": 0, "visibility": 0, "masks": 0}.get(key, np.nan)
