"""The editor's export: the edited people as a reconstruction, written by a low-priority process.

TRC, BVH and JSON, in a process of its own at nice 19 so the page stays responsive.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .sessions import EditWorkspace


def edited_reconstruction(ws: EditWorkspace) -> Any:
    """The workspace's people with their edits, as a Reconstruction.

    ``provenance['edited_frames']``: per person id, the frame numbers an edit changed.

    A single video: the edited body (every joint ``ESTIMATED``, the camera-aligned model frame). A reconstruction:
    the source with, for every person who has an editing session, the frames an edit changed replaced by the
    edited body's joints (``ESTIMATED``; joints the body lacks are missing there); every other frame and person
    exactly as reconstructed.
    """
    from dataclasses import replace

    from ..body.fit import skeleton_from_body
    from ..edit.log import Diff
    from ..reconstruction import JointStatus

    sessions = [ws.person(p) for p in sorted(ws.people) if ws.has_session(p)]
    if ws.source is None:
        track = sessions[0].session.track
        recon = track.to_reconstruction()
        frames = Diff.between(sessions[0].session.log.base(), track).frames
        return replace(recon, provenance={**recon.provenance, "source": ws.target.path.name,
                                          "edited_frames": {"0": [int(track.frames[t]) for t in frames]}})
    src = ws.source
    pts, conf, status = src.points_3d.copy(), src.confidence.copy(), src.status.copy()
    reproj, n_views = src.reproj_error_px.copy(), src.n_views.copy()
    edited: dict[str, list[int]] = {}
    ids = [int(i) for i in src.person_ids]
    for o in sessions:
        track = o.session.track
        changed = Diff.between(o.session.log.base(), track).frames
        edited[str(o.person)] = [int(src.frames[t]) for t in changed]
        if not len(changed):
            continue
        k = ids.index(o.person)
        body = skeleton_from_body(track.positions()[changed], src.skeleton)
        ok = np.isfinite(body).all(-1)
        pts[changed, k] = body
        conf[changed, k] = ok.astype(float)
        status[changed, k] = np.where(ok, JointStatus.ESTIMATED, JointStatus.MISSING)
        reproj[changed, k] = np.nan
        n_views[changed, k] = 0
    return replace(src, points_3d=pts, confidence=conf, status=status, reproj_error_px=reproj, n_views=n_views,
                   provenance={**src.provenance, "edited": True, "edited_frames": edited})


EXPORT_NICE = 19  # the export process's niceness: it runs on what the editor leaves


class ExportWorker:
    """The editor's export process: one worker, spawned at the first export, at the lowest CPU priority.

    Exports run there so that the BVH fit never holds the server's interpreter, and at nice 19 so that on a small
    machine the page, the server and the browser keep the CPU while it runs (the scheduler's weight of a nice 19
    process is 1.5% of a nice 0 one's; at nice 10, 11%) — from its first import on: the priority is set as soon as
    it is spawned, not by its initializer (which runs after the interpreter has loaded polypose).
    """

    def __init__(self) -> None:
        import multiprocessing

        before = {p.pid for p in multiprocessing.active_children()}
        # spawned, not forked: forking a threaded server is unsafe
        self._pool = multiprocessing.get_context("spawn").Pool(1, initializer=_lower_priority)
        for child in multiprocessing.active_children():  # at nice 19 from its first import on, not only after them
            if child.pid not in before and child.pid is not None:
                with contextlib.suppress(OSError):
                    os.setpriority(os.PRIO_PROCESS, child.pid, EXPORT_NICE)

    async def export(self, recon: Any, out: Path) -> list[str]:
        """:func:`write_exports` in the worker; the paths written."""
        import asyncio

        loop = asyncio.get_running_loop()
        done: asyncio.Future[list[str]] = loop.create_future()

        def settle(fn: Callable[[Any], Any], value: Any) -> None:
            loop.call_soon_threadsafe(lambda: done.done() or fn(value))

        self._pool.apply_async(write_exports, (recon, out), callback=lambda v: settle(done.set_result, v),
                               error_callback=lambda e: settle(done.set_exception, e))
        return await done

    def close(self) -> None:
        """Stop the worker now (an export under way is abandoned: its files are written whole or not at all)."""
        self._pool.terminate()
        self._pool.join()


def _lower_priority() -> None:
    now = os.nice(0)
    if now < EXPORT_NICE:
        os.nice(EXPORT_NICE - now)


def write_exports(recon: Any, out: Path) -> list[str]:
    """``recon`` as ``out/reconstruction.json``, ``edited*.trc`` and ``edited*.bvh`` (one per person); the paths.

    A plain function of picklable arguments: the editor runs it in a worker process, so that the BVH fit does not
    hold the server's interpreter while the page waits.
    """
    from ..io.export import write_bvh_people, write_trc
    from ..io.reconstruction import write_reconstruction

    out.mkdir(parents=True, exist_ok=True)
    paths = [write_reconstruction(recon, out / "reconstruction.json")]
    paths += write_trc(recon, out / "edited.trc", axes="zup" if recon.rig is None else "yup")
    paths += write_bvh_people(recon, out / "edited.bvh")
    return [str(p) for p in paths]
