"""The browser editor's server (iPose §4, Fig. 2) on NiceGUI: the routes, the guard, what the pages draw.

:class:`Editor` holds one input's people (:class:`~polypose.app.sessions.EditWorkspace`) for every tab: frames,
projections, the per-view disagreement, the state JSON. Each tab is an :class:`~polypose.app.page.EditorPage`
(layout, view state, actions); every change of a pose goes through that person's ``EditSession``.

Serving: frames come from ``/polypose/frame/<camera>/<index>.jpg`` (``?x0&y0&s&w&h``: the part a zoomed view
shows; ``?view=second|thumb``: who asks), decoded from the session's videos (no file of the disk is served) by one
worker, the main view first (:class:`FrameQueue`); ``/polypose/api/state?t&camera&person``
returns a person's pose as JSON (for scripts and tests). Bound to 127.0.0.1 by default; on another interface every
request needs the token printed in the terminal (``?token=`` once, then a cookie). Request bodies over 1 MiB are
refused. On exit (Ctrl-C included) every log is checkpointed and closed and the editing folder's lock released.
"""

from __future__ import annotations

import hmac
import itertools
import json
import queue
import socket
import threading
from collections.abc import Awaitable, Callable, MutableMapping
from concurrent.futures import Future
from http.cookies import SimpleCookie
from typing import Any
from urllib.parse import parse_qs

import cv2
import numpy as np

from ..body.model import JOINTS, PARENTS
from ..body.surface import sample_surface
from ..edit.pose import HANDLES, Pose
from ..edit.session import EditSession
from ..errors import PolyposeError
from .export import ExportWorker
from .frames import SessionMedia
from .render import (
    ViewWindow,
)
from .sessions import EditLock, EditWorkspace

MAX_BODY_BYTES = 1 << 20
DISPLAY_HEIGHT_PX = 720  # the frame, the timeline and the panel fit a 1000 px tall window
THUMB_SCALE = 0.3  # the other cameras' thumbnails, of the main view's scale
TOKEN_COOKIE = "polypose_token"

Scope = MutableMapping[str, Any]
ASGIApp = Callable[[Scope, Callable[[], Awaitable[Any]], Callable[[Any], Awaitable[None]]], Awaitable[None]]


class GuardMiddleware:
    """ASGI guard: the token (when one is set) on every HTTP and websocket request, and a request size limit."""

    def __init__(self, app: ASGIApp, token: str | None, max_body: int = MAX_BODY_BYTES) -> None:
        self.app, self.token, self.max_body = app, token, max_body

    async def __call__(self, scope: Scope, receive: Callable[[], Awaitable[Any]],
                       send: Callable[[Any], Awaitable[None]]) -> None:
        """Check, then pass the request on (or answer 401 / 413)."""
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode().lower(): v.decode() for k, v in scope.get("headers", [])}
        if scope["type"] == "http" and int(headers.get("content-length", "0") or 0) > self.max_body:
            await _plain(send, 413, "request body too large")
            return
        set_cookie = False
        if self.token is not None:
            query = parse_qs(scope.get("query_string", b"").decode())
            cookie = SimpleCookie(headers.get("cookie", ""))
            given = query.get("token", [None])[0] or (cookie[TOKEN_COOKIE].value if TOKEN_COOKIE in cookie else None)
            if given is None or not hmac.compare_digest(given, self.token):
                if scope["type"] == "websocket":
                    await send({"type": "websocket.close", "code": 4401})
                    return
                await _plain(send, 401, "polypose edit: this editor needs the token shown in its terminal "
                                        "(open the URL printed there)")
                return
            set_cookie = "token" in query
        if set_cookie and scope["type"] == "http":
            async def send_with_cookie(message: Any) -> None:
                if message["type"] == "http.response.start":
                    message.setdefault("headers", []).append(
                        (b"set-cookie", f"{TOKEN_COOKIE}={self.token}; HttpOnly; SameSite=Strict; Path=/".encode()))
                await send(message)
            await self.app(scope, receive, send_with_cookie)
            return
        await self.app(scope, receive, send)


async def _plain(send: Callable[[Any], Awaitable[None]], status: int, text: str) -> None:
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"text/plain; charset=utf-8")]})
    await send({"type": "http.response.body", "body": text.encode()})


class FrameQueue:
    """Frames made one at a time, most wanted first: the main view, the second view, thumbnails, read-ahead.

    A frame step asks for up to six images (main view, second view, one thumbnail per other camera). Made in the
    web server's threads all at once they shared two cores with the browser (and an export), and the one the user
    waits for — the main view — came last as often as first (decode 40–160 ms, encode up to 250 ms each, measured
    during an export). One worker, highest priority first, makes the main view's image as soon as the one in hand
    is done, then reads the next frame ahead so that the next step finds it decoded.
    """

    MAIN, SECOND, THUMB, AHEAD = range(4)

    def __init__(self) -> None:
        self._jobs: queue.PriorityQueue[tuple[int, int, Future[Any] | None, Callable[[], Any]]] = queue.PriorityQueue()
        self._order = itertools.count()
        self._ahead: set[tuple[int, int]] = set()
        threading.Thread(target=self._work, name="polypose-frames", daemon=True).start()

    def make(self, priority: int, job: Callable[[], bytes]) -> bytes:
        """Run ``job`` in turn (its priority's place in the queue) and return what it made."""
        done: Future[bytes] = Future()
        self._jobs.put((priority, next(self._order), done, job))
        return done.result()

    def read_ahead(self, key: tuple[int, int], job: Callable[[], Any]) -> None:
        """Queue ``job`` (a decode for later) after everything else; once per ``key`` while it waits."""
        if key not in self._ahead:
            self._ahead.add(key)

            def ahead() -> Any:
                self._ahead.discard(key)
                return job()

            self._jobs.put((self.AHEAD, next(self._order), None, ahead))

    def _work(self) -> None:
        while True:
            _p, _n, done, job = self._jobs.get()
            try:
                out = job()
            except Exception as exc:  # handed to the request that waits; a read-ahead that fails is dropped
                if done is not None:
                    done.set_exception(exc)
            else:
                if done is not None:
                    done.set_result(out)


class Editor:
    """The editor's server side for one input: its people (one editing session each), frames, state for the API."""

    def __init__(self, ws: EditWorkspace) -> None:
        self.ws = ws
        self.rig = ws.source.rig if ws.source is not None else None
        first = ws.person(ws.current).session.track
        self.n_frames = first.n_frames
        self.frames = first.frames
        self._image_size = (int(first.image_size[0]), int(first.image_size[1]))
        self._exports: ExportWorker | None = None

    def exports(self) -> ExportWorker:
        """The export process (started on first use)."""
        if self._exports is None:
            self._exports = ExportWorker()
        return self._exports

    def close(self) -> None:
        """Stop the export process."""
        if self._exports is not None:
            self._exports.close()

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The cameras, in the rig's order."""
        return self.ws.camera_names

    def session(self, person: int) -> EditSession:
        """Person ``person``'s editing session."""
        return self.ws.person(person).session

    # --- images ------------------------------------------------------------------------------------------
    def scale(self, camera: int) -> float:
        """Display pixels per image pixel of ``camera`` when the whole frame is shown (at most DISPLAY_HEIGHT_PX)."""
        return min(1.0, DISPLAY_HEIGHT_PX / self.camera_size(camera)[1])

    def camera_size(self, camera: int) -> tuple[int, int]:
        """(w, h) px of ``camera``'s images."""
        if self.rig is None:
            return self._image_size
        w, h = self.rig[camera].image_size
        return int(w), int(h)

    def whole(self, camera: int) -> ViewWindow:
        """The main view showing all of ``camera``'s frame."""
        return ViewWindow.whole(self.camera_size(camera), self.scale(camera))

    def frame_jpeg(self, camera: int, t: int, window: ViewWindow | None = None, scale: float | None = None) -> bytes:
        """Frame index t of ``camera`` as JPEG.

        The part ``window`` shows at its size, else the whole frame at display scale (or ``scale``).
        """
        rgb = self.ws.media.rgb(t, camera)
        if window is None:
            s = self.scale(camera) if scale is None else scale
            img = cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else rgb
        else:
            img = _window_image(rgb, window)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return bytes(buf)

    # --- the people ------------------------------------------------------------------------------------
    def points_px(self, person: int, t: int, camera: int, pose: Pose | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Body points (25, 2) and surface samples (M, 2) in image px for frame t (a preview pose if given)."""
        track = self.session(person).track
        P = (pose or track.pose(t)).fk(track.model)[0]
        view = track.view(t, camera)
        cloud, _ = sample_surface(P, track.shape.height_m, 24)
        return view.project(P), view.project(cloud)

    def others(self, t: int, person: int) -> list[tuple[int, np.ndarray]]:
        """(id, (25, 3) world m) of everybody but ``person`` seen in frame index t (6 body points or more).

        Their edited body where their session is open, else the reconstruction's joints.
        """
        from ..body.fit import body_points

        src = self.ws.source
        if src is None:
            return []
        out = []
        for k, q in enumerate(int(i) for i in src.person_ids):
            if q == person:
                continue
            P = self.session(q).positions(t) if self.ws.is_open(q) else body_points(src.points_3d[t, k],
                                                                                     src.skeleton)
            if np.isfinite(P).all(-1).sum() >= 6:
                out.append((q, np.asarray(P, float)))
        return out

    def others_px(self, t: int, camera: int, person: int) -> list[tuple[int, np.ndarray]]:
        """:meth:`others` as (id, (25, 2) image px) in ``camera``."""
        if self.rig is None:
            return []
        return [(q, np.asarray(self.rig[camera].project(P), float)) for q, P in self.others(t, person)]

    def disagreement_px(self, person: int, t: int) -> dict[str, float | None]:
        """Per camera: mean px between the pose's handles and this person's detection in that view.

        None where there are no detections or nobody detected near the person.
        """
        media = self.ws.media
        session = self.session(person)
        if not isinstance(media, SessionMedia):
            return {}
        return {name: media.disagreement_px(t, c, session.handles_px(t, c), session.base_handles_px(t, c))
                for c, name in enumerate(self.camera_names)}

    def state_json(self, t: int, camera: int = 0, person: int | None = None) -> dict[str, Any]:
        """The current pose of frame index t as plain JSON values (``/polypose/api/state``)."""
        pid = self.ws.current if person is None else person
        session = self.session(pid)
        track = session.track
        P = session.positions(t)
        bones = np.linalg.norm(P[1:24] - P[PARENTS[1:]], axis=-1)
        return {"version": session.version, "person": pid, "people": {str(k): v for k, v in self.ws.people.items()},
                "camera_names": list(self.camera_names), "frame_index": t, "frame": int(track.frames[t]),
                "n_frames": track.n_frames, "joints": list(JOINTS) + ["head_top"], "positions_m": P.tolist(),
                "bone_lengths_m": bones.tolist(), "handles": [JOINTS[j] for j in HANDLES],
                "handles_px": session.handles_px(t, camera).tolist(),
                "edited_frames": session.edited_frames(), "shape": vars(track.shape),
                "weak": None if track.weak is None else track.weak[t].tolist(),
                "detections_px": self._detections_px(session, t, camera),
                "disagreement_px": self.disagreement_px(pid, t), "read_only": self.ws.read_only}

    def _detections_px(self, session: EditSession, t: int, camera: int) -> list[list[float | None]] | None:
        """The detector's positions of the handles in frame index t (``HANDLES`` order; None where missing)."""
        media = session.media
        det = media.handle_detections_px(camera) if media is not None else None
        if det is None:
            return None
        return [[None if not np.isfinite(v) else float(v) for v in row] for row in det[t]]


def _window_image(rgb: np.ndarray, w: ViewWindow) -> np.ndarray:
    """The part of an image a window shows, at the window's size (black outside the image)."""
    M = np.array([[w.scale, 0, -w.scale * w.x0], [0, w.scale, -w.scale * w.y0]])
    if w.scale < 1:  # shrink first (area averaging), then place: no aliasing
        small = cv2.resize(rgb, None, fx=w.scale, fy=w.scale, interpolation=cv2.INTER_AREA)
        M = np.array([[1.0, 0, -w.scale * w.x0], [0, 1.0, -w.scale * w.y0]])
        rgb = small
    return cv2.warpAffine(rgb, M, (w.width, w.height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def build_app(editor: Editor, token: str | None) -> Any:
    """Register the page and the routes on NiceGUI's app; returns it."""
    from fastapi import HTTPException, Response
    from nicegui import app, ui

    app.add_middleware(GuardMiddleware, token=token)
    T = editor.n_frames
    n_cams = len(editor.camera_names)

    def check(t: int, camera: int) -> None:
        if not (0 <= t < T) or not (0 <= camera < n_cams):
            raise HTTPException(404, f"frame index 0..{T - 1}, camera 0..{n_cams - 1}")

    frames = FrameQueue()
    media = editor.ws.media

    @app.get("/polypose/frame/{camera}/{t}.jpg")
    def frame(camera: int, t: int, thumb: int = 0, view: str = "main", x0: float | None = None,
              y0: float | None = None, s: float | None = None, w: int | None = None,
              h: int | None = None) -> Response:
        check(t, camera)
        priority = {"main": FrameQueue.MAIN, "second": FrameQueue.SECOND, "thumb": FrameQueue.THUMB}.get(view)
        if priority is None:
            raise HTTPException(422, "view is main, second or thumb")
        if thumb:
            priority = FrameQueue.THUMB
        if None not in (x0, y0, s, w, h):
            assert x0 is not None and y0 is not None and s is not None and w is not None and h is not None
            if not (0 < s <= 16 and 0 < w <= 4096 and 0 < h <= 4096):
                raise HTTPException(422, "window out of range")
            window = ViewWindow(x0, y0, s, w, h)
            data = frames.make(priority, lambda: editor.frame_jpeg(camera, t, window))
        else:
            scale = THUMB_SCALE * editor.scale(camera) if thumb else None
            data = frames.make(priority, lambda: editor.frame_jpeg(camera, t, scale=scale))
        if priority == FrameQueue.MAIN and t + 1 < T and not media.has(t + 1, camera):  # the next step's frame
            frames.read_ahead((camera, t + 1), lambda: media.rgb(t + 1, camera))
        return Response(data, media_type="image/jpeg", headers={"Cache-Control": "max-age=3600"})

    @app.get("/polypose/api/state")
    def state(t: int = 0, camera: int = 0, person: int | None = None) -> Response:
        check(t, camera)
        if person is not None and person not in editor.ws.people:
            raise HTTPException(404, f"people: {sorted(editor.ws.people)}")
        return Response(json.dumps(editor.state_json(t, camera, person)), media_type="application/json")

    @ui.page("/")
    async def page() -> None:
        from .page import EditorPage

        await EditorPage(editor).build()

    app.on_shutdown(editor.ws.close)
    return app


def check_port_free(host: str, port: int) -> None:
    """One clear line when ``port`` cannot be served on ``host`` (before anything is opened or printed).

    A bind and close on the editor's own address: nothing is sent or received.
    """
    try:
        info = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
        with socket.socket(info[0], socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will
            s.bind(info[4])
    except OSError as exc:
        raise PolyposeError(f"cannot serve on {host}:{port} ({exc.strerror or exc}); another program (another "
                            "editor?) uses it", fix="choose another with --port") from None


def serve(ws: EditWorkspace, host: str = "127.0.0.1", port: int = 8765, token: str | None = None,
          show: bool = False, lock: EditLock | None = None) -> None:
    """Run the editor until interrupted (``token`` is required unless ``host`` is a loopback address).

    On exit (Ctrl-C included) every session's log is checkpointed and closed, then ``lock`` released.
    """
    from nicegui import app, ui
    from nicegui import run as nicegui_run

    # the export's worker process: spawned, not forked — forking a threaded server is unsafe (Python's advice;
    # NiceGUI warns and will default to spawn)
    nicegui_run.process_pool_start_method = "spawn"
    editor = Editor(ws)
    app.on_shutdown(editor.close)
    build_app(editor, token)
    if lock is not None:
        app.on_shutdown(lock.release)
    ui.run(host=host, port=port, reload=False, show=show, title="polypose edit", uvicorn_logging_level="warning",
           favicon="🦴")
