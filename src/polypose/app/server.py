"""The browser editor (iPose §4, Fig. 2) on NiceGUI: UI only; every change goes through ``EditSession``.

Layout: a header naming the input, the person and the camera; the person list (every person of a reconstruction;
click one, or click them in the frame, to edit them) and, for a calibrated rig, the camera selector; the frame with
the edited body (point cloud, bones, coloured handles for the 15 movable joints, sized to the body) over the other
people dimmed — wheel to zoom about the cursor, drag the background to pan, "fit person" to crop around the person
and follow them (iPose's crop); below it the timeline with play (at the video's rate) / scrub and markers on edited
frames, and per view the disagreement of the pose with that view's detections. On the right the panel (mode camera /
shape / pose, undo / redo, auto-snap, propagation with τ, export), the 3D view, a large second view of another
camera (calibrated rigs; its width adjustable), the other viewpoints (the rig's other cameras with the pose
reprojected, or side and top views to change depth for a single video), shape sliders and the rotation widget.
Keys: space play, ←/→ frames, ctrl-z undo, ctrl-shift-z redo. Each tab's person, frame, camera, τ and auto-snap
are kept in the editing folder (``ui.json``); an edit in one tab is pushed to the others.

Serving: frames come from ``/polypose/frame/<camera>/<index>.jpg`` (``?x0&y0&s&w&h``: the part a zoomed view
shows), decoded from the session's videos (no file of
the disk is served); ``/polypose/api/state`` returns the current pose as JSON (for scripts and tests). Bound to
127.0.0.1 by default; on another interface every request needs the token printed in the terminal (``?token=`` once,
then a cookie). Request bodies over 1 MiB are refused.
"""

from __future__ import annotations

import base64
import hmac
import json
import time
from collections.abc import Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from http.cookies import SimpleCookie
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

import cv2
import numpy as np

from ..body.model import JOINTS, PARENTS, Shape
from ..body.surface import sample_surface
from ..edit.camera_mode import drag_box, scale_box
from ..edit.pose import HANDLES, Pose, drag_joint
from ..edit.session import EditSession
from ..edit.views import WeakView
from .render import (
    ViewWindow,
    box_corner,
    handle_radius_px,
    nearest_handle,
    ortho_coordinate,
    ortho_uv,
    ortho_view_svg,
    overlay_svg,
)
from .sessions import EditLock, EditWorkspace, SessionMedia, edited_reconstruction, write_exports

MAX_BODY_BYTES = 1 << 20
DISPLAY_HEIGHT_PX = 720  # the frame, the timeline and the panel fit a 1000 px tall window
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


@dataclass
class ViewState:
    """One browser tab's UI state (the edits themselves live in the sessions)."""

    person: int = 0
    t: int = 0
    camera: int = 0
    mode: str = "pose"
    selected: int | None = None
    drag_joint: int | None = None
    drag_box: str | None = None  # "move" or a corner
    drag_from: tuple[float, float] = (0.0, 0.0)
    pan_from: tuple[float, float, ViewWindow] | None = None  # display px where a background drag began, the view
    auto_snap: bool = True
    tau: int = 5
    playing: bool = False
    play_from: tuple[float, int] = (0.0, 0)  # (wall clock, frame index) when play began
    last_drag_ms: float = 0.0
    chain: bool = False  # drags move the joints below the dragged one with it (the limb follows)
    last_drag: tuple[int, int, int, tuple[float, float]] | None = None  # (t, joint, camera, px) of the last drag
    ortho_drag: tuple[str, int] | None = None  # ("side" | "top", joint) while a depth handle is held
    window: ViewWindow | None = None  # the main view's zoom and pan (None: the whole frame)
    follow: bool = False  # the main view follows the person ("fit person")
    second: int = 1  # the large second view's camera (calibrated sessions)
    second_width: int = 480
    busy: bool = False  # a person's session is being opened: the frame takes no input
    drawn_version: tuple[int, int] = (-1, -1)  # (person, version) last drawn: another tab's edit redraws this one
    full_due: float | None = None  # when the views a frame step left out are drawn (perf_counter s)
    markers: tuple[int, ...] | None = None  # the edited frames the timeline shows


class Editor:
    """The editor's server side for one input: its people (one editing session each), frames, state for the API."""

    def __init__(self, ws: EditWorkspace) -> None:
        self.ws = ws
        self.rig = ws.source.rig if ws.source is not None else None
        first = ws.person(ws.current).session.track
        self.n_frames = first.n_frames
        self.frames = first.frames
        self._image_size = (int(first.image_size[0]), int(first.image_size[1]))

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

    def others_px(self, t: int, camera: int, person: int) -> list[tuple[int, np.ndarray]]:
        """(id, (25, 2) image px) of everybody but ``person`` in frame index t.

        Their edited body where their session is open, else the reconstruction's joints.
        """
        from ..body.fit import body_points

        src = self.ws.source
        if src is None or self.rig is None:
            return []
        out = []
        for k, q in enumerate(int(i) for i in src.person_ids):
            if q == person:
                continue
            P = self.session(q).positions(t) if self.ws.is_open(q) else body_points(src.points_3d[t, k],
                                                                                     src.skeleton)
            if np.isfinite(P).all(-1).sum() >= 6:
                out.append((q, np.asarray(self.rig[camera].project(P), float)))
        return out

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
        ui_state = self.ws.ui_state()
        return {"version": session.version, "person": pid, "people": {str(k): v for k, v in self.ws.people.items()},
                "camera_names": list(self.camera_names), "frame_index": t, "frame": int(track.frames[t]),
                "n_frames": track.n_frames, "joints": list(JOINTS) + ["head_top"], "positions_m": P.tolist(),
                "bone_lengths_m": bones.tolist(), "handles": [JOINTS[j] for j in HANDLES],
                "handles_px": session.handles_px(t, camera).tolist(),
                "edited_frames": session.edited_frames(), "shape": vars(track.shape),
                "weak": None if track.weak is None else track.weak[t].tolist(),
                "detections_px": self._detections_px(session, t, camera),
                "disagreement_px": self.disagreement_px(pid, t), "read_only": self.ws.read_only,
                "ui": ui_state}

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
    from nicegui import app, run, ui

    app.add_middleware(GuardMiddleware, token=token)
    T = editor.n_frames
    n_cams = len(editor.camera_names)

    def check(t: int, camera: int) -> None:
        if not (0 <= t < T) or not (0 <= camera < n_cams):
            raise HTTPException(404, f"frame index 0..{T - 1}, camera 0..{n_cams - 1}")

    @app.get("/polypose/frame/{camera}/{t}.jpg")
    def frame(camera: int, t: int, thumb: int = 0, x0: float | None = None, y0: float | None = None,
              s: float | None = None, w: int | None = None, h: int | None = None) -> Response:
        check(t, camera)
        if None not in (x0, y0, s, w, h):
            assert x0 is not None and y0 is not None and s is not None and w is not None and h is not None
            if not (0 < s <= 16 and 0 < w <= 4096 and 0 < h <= 4096):
                raise HTTPException(422, "window out of range")
            data = editor.frame_jpeg(camera, t, ViewWindow(x0, y0, s, w, h))
        else:
            data = editor.frame_jpeg(camera, t, scale=THUMB_SCALE * editor.scale(camera) if thumb else None)
        return Response(data, media_type="image/jpeg", headers={"Cache-Control": "max-age=3600"})

    @app.get("/polypose/api/state")
    def state(t: int = 0, camera: int = 0, person: int | None = None) -> Response:
        check(t, camera)
        if person is not None and person not in editor.ws.people:
            raise HTTPException(404, f"people: {sorted(editor.ws.people)}")
        return Response(json.dumps(editor.state_json(t, camera, person)), media_type="application/json")

    @ui.page("/")
    async def page() -> None:
        await _page(editor, ui, run)

    app.on_shutdown(editor.ws.close)
    return app


THUMB_SCALE = 0.3
MAX_ZOOM = 4.0  # display px per image px at most


async def _page(editor: Editor, ui: Any, run: Any) -> None:
    ws = editor.ws
    vs = ViewState()
    T = editor.n_frames
    calibrated = editor.rig is not None
    remembered = ws.ui_state()
    last = remembered.get("person")
    vs.person = int(last) if last is not None and int(last) in ws.people and ws.has_session(int(last)) else ws.current
    _restore(vs, remembered.get("people", {}).get(str(vs.person), {}), T, len(editor.camera_names))
    if not ws.is_open(vs.person):
        await run.io_bound(ws.person, vs.person)

    def cur() -> EditSession:
        return editor.session(vs.person)

    def window() -> ViewWindow:
        return vs.window or editor.whole(vs.camera)

    def title() -> str:
        cam = f" — camera {editor.camera_names[vs.camera]}" if calibrated else ""
        ro = " (read-only)" if ws.read_only else ""
        return f"polypose edit — {ws.target.name} — person {vs.person}{cam}{ro}"

    edits: list[Any] = []  # the controls that change the session (disabled when read-only)
    header = ui.label().classes("text-base font-medium").props("id=header")
    with ui.dialog().props("persistent") as busy, ui.card().classes("items-center"):
        ui.spinner(size="lg")
        busy_text = ui.label().props("id=busy")
    ui.label(ws.description).classes("text-sm text-gray-600")

    def frame_url(camera: int, t: int, thumb: bool = False) -> str:
        if thumb:
            return f"/polypose/frame/{camera}/{t}.jpg?thumb=1"
        w = window()
        return (f"/polypose/frame/{camera}/{t}.jpg?x0={w.x0:.2f}&y0={w.y0:.2f}&s={w.scale:.5f}&w={w.width}"
                f"&h={w.height}")

    with ui.row().classes("w-full no-wrap items-start"):
        with ui.column():
            with ui.row().classes("items-center gap-2"):
                people_row = ui.row().classes("gap-1 items-center").props("id=people")
                if calibrated:
                    cam_sel = ui.select({c: n for c, n in enumerate(editor.camera_names)}, value=vs.camera,
                                        label="camera").props("dense id=camera-select").classes("w-32")
                fit_btn = ui.button("fit person").props("dense flat id=fit-person").tooltip(
                    "zoom on the person and follow them from frame to frame (wheel: zoom, drag the background: pan)")
                ui.button("whole frame").props("dense flat id=zoom-reset").on_click(lambda: reset_zoom())
            image = ui.interactive_image(frame_url(vs.camera, vs.t), events=["mousedown", "mousemove", "mouseup"],
                                         cross=False, sanitize=False)
            # sanitize=False: the overlay is generated here from numbers and fixed names only (no user text);
            # DOMPurify on every drag update would cost the round trip
            image.props("id=frame-view")
            with ui.row().classes("items-center w-full"):
                play = ui.button(icon="play_arrow").props("id=play dense")
                slider = ui.slider(min=0, max=T - 1, value=vs.t).props("label-always").classes("w-96")
                frame_label = ui.label()
            markers = ui.row().classes("gap-1")
            status = ui.label().classes("text-xs text-gray-500").props("id=status").style(
                "max-width: 600px; overflow-wrap: anywhere")
            disagreement = ui.label().classes("text-sm").props("id=view-disagreement")
            notice = ui.label().classes("text-xs text-gray-700").props("id=propagation-notice").style(
                "max-width: 600px")
        with ui.column().classes("gap-2"):
            with ui.row().classes("items-center"):
                mode = ui.toggle(["camera", "shape", "pose"], value="pose").props("id=mode")
                edits.append(ui.button("undo", on_click=lambda: do(cur().undo)).props("id=undo dense"))
                edits.append(ui.button("redo", on_click=lambda: do(cur().redo)).props("id=redo dense"))
            mode_note = ui.label().classes("text-xs text-orange-800").props("id=mode-note").style("max-width: 420px")
            with ui.row().classes("items-center"):
                chain_box = ui.checkbox("limb follows", value=False).props("id=chain").tooltip(
                    "a dragged joint carries the joints below it (off: the paper's ring / two-bone constraints "
                    "keep them)")
                edits.append(ui.button("flip", on_click=lambda: flip()).props("id=flip dense"))
                edits[-1].tooltip(
                    "the selected joint to the other side of its ring or sphere: same image position, the other "
                    "depth")
            with ui.row().classes("items-center"):
                snap_box = ui.checkbox("auto-snap", value=vs.auto_snap).props("id=auto-snap").tooltip(
                    "after a drag, fit the limb to the person's mask in this frame")
                snap_box.set_visibility(not calibrated)  # a calibrated session has no person masks to snap to
                tau_in = ui.number("τ frames", value=vs.tau, min=0, max=60, step=1, precision=0).props(
                    "dense id=tau").classes("w-24")
                edits.append(ui.button("propagate", on_click=lambda: propagate()).props("id=propagate dense"))
                edits.append(ui.button("export", on_click=lambda: export()).props("id=export dense"))
            others = ui.row().classes("gap-1")
            scene = ui.scene(width=380, height=300, grid=(4, 8)).props("id=scene3d")
            scene.move_camera(x=0.6, y=-2.2, z=1.4, look_at_x=0.0, look_at_y=0.0, look_at_z=0.85)
            if calibrated and len(editor.camera_names) > 1:
                with ui.row().classes("items-center gap-2"):
                    second_sel = ui.select({c: n for c, n in enumerate(editor.camera_names)}, value=vs.second,
                                           label="second view").props("dense id=second-camera").classes("w-32")
                    second_w = ui.slider(min=240, max=960, step=20, value=vs.second_width).props(
                        "id=second-width").classes("w-40").tooltip("the second view's width")
                second = ui.interactive_image(frame_url(vs.second, vs.t, thumb=True), sanitize=False).props(
                    "id=second-view")
            with ui.expansion("shape", value=False).classes("w-96"):
                sliders: dict[str, Any] = {}
                for name, lo, hi in (("height_m", 1.2, 2.2), ("leg_scale", 0.7, 1.3), ("arm_scale", 0.7, 1.3),
                                     ("torso_scale", 0.7, 1.3), ("shoulder_width_m", 0.2, 0.55),
                                     ("hip_width_m", 0.1, 0.4)):
                    ui.label(name).classes("text-xs")
                    sliders[name] = ui.slider(min=lo, max=hi, step=0.005,
                                              value=float(getattr(cur().track.shape, name) or 0)).props("label")
                edits.append(ui.button("apply shape", on_click=lambda: apply_shape()).props("id=apply-shape dense"))
            with ui.expansion("rotate joint (3D widget)", value=False).classes("w-96"):
                joint_sel = ui.select({j: JOINTS[j] for j in range(24)}, value=JOINTS.index("left_elbow"))
                rot = {a: ui.slider(min=-45, max=45, step=1, value=0).props("label") for a in "xyz"}
                edits.append(ui.button("rotate", on_click=lambda: rotate()).props("id=rotate dense"))

    # --- drawing -----------------------------------------------------------------------------------------
    def follow_window() -> None:
        if not vs.follow:
            return
        p2, _ = editor.points_px(vs.person, vs.t, vs.camera)
        ok = np.isfinite(p2).all(-1)
        if ok.sum() < 3:
            return
        box = np.array([*p2[ok].min(0), *p2[ok].max(0)])
        fit = editor.whole(vs.camera)
        vs.window = window().around(box, editor.camera_size(vs.camera), fit.scale, MAX_ZOOM)

    def draw_overlay(pose: Pose | None = None, weak_preview: Any = None) -> None:
        session = cur()
        track = session.track
        if weak_preview is not None:
            P = track.pose(vs.t).fk(track.model)[0]
            cloud, _ = sample_surface(P, track.shape.height_m, 24)
            view = WeakView(weak_preview)
            p2, c2 = view.project(P), view.project(cloud)
        else:
            p2, c2 = editor.points_px(vs.person, vs.t, vs.camera, pose)
        box = None
        if vs.mode == "camera" and track.weak is not None:
            box = np.array([*np.nanmin(p2, 0), *np.nanmax(p2, 0)])
        w = window()
        image.set_content(overlay_svg(p2, c2, w.scale, vs.selected, box, handles=vs.mode == "pose",
                                      offset=(w.x0, w.y0), others=editor.others_px(vs.t, vs.camera, vs.person)))

    def draw_3d() -> None:
        track = cur().track
        P = cur().positions(vs.t)
        origin = P[0].copy()
        Q = P - origin
        if track.rig is None:  # camera-aligned model frame → z up for the viewer
            Q = np.stack([Q[:, 0], Q[:, 2], -Q[:, 1]], axis=-1)
        floor = np.nanmin(Q[:, 2])
        Q[:, 2] -= floor  # feet on the grid
        scene.clear()
        with scene:
            for _q, R in _other_positions(editor, vs):
                Rq = R - origin
                Rq[:, 2] -= floor
                for j in range(1, 25):
                    p = JOINTS.index("head") if j == 24 else int(PARENTS[j])
                    if np.isfinite(Rq[[p, j]]).all():
                        scene.line(Rq[p].tolist(), Rq[j].tolist()).material("#90a4ae")
            for j in range(1, 25):
                p = JOINTS.index("head") if j == 24 else int(PARENTS[j])
                scene.line(Q[p].tolist(), Q[j].tolist()).material("#26a69a")
            for j in HANDLES:
                scene.sphere(0.035).move(*Q[j].tolist()).material("#ff7043" if j == vs.selected else "#ffca28")

    def draw_people() -> None:
        people_row.clear()
        with people_row:
            ui.label("people:").classes("text-sm")
            for q in sorted(ws.people):
                b = ui.button(f"#{q} · {ws.people[q]} frames", on_click=lambda _e, q=q: switch_person(q)).props(
                    f"dense no-caps id=person-{q}" + ("" if q == vs.person else " flat"))
                b.tooltip("the person edited" if q == vs.person else f"edit person {q} (or click them in the frame)")

    def draw_second() -> None:
        if not (calibrated and len(editor.camera_names) > 1):
            return
        c = vs.second if vs.second != vs.camera else (vs.camera + 1) % len(editor.camera_names)
        if second_sel.value != c:
            second_sel.value = c
        s = vs.second_width / editor.camera_size(c)[0]
        p2, _ = editor.points_px(vs.person, vs.t, c)
        second.set_source(f"/polypose/frame/{c}/{vs.t}.jpg?x0=0&y0=0&s={s:.5f}&w={vs.second_width}"
                          f"&h={round(editor.camera_size(c)[1] * s)}")
        second.set_content(overlay_svg(p2, None, s, handles=False, others=editor.others_px(vs.t, c, vs.person),
                                       ids=False))
        second.style(f"width: {vs.second_width}px")

    views: dict[Any, Any] = {}  # the other cameras' thumbnails (camera → (column, image)) or the depth views

    def draw_others() -> None:
        """Update the other viewpoints in place (made once: a click on one is never lost to a rebuild)."""
        if calibrated and len(editor.camera_names) > 1:
            if not views:
                with others:
                    for c, name in enumerate(editor.camera_names):
                        s = THUMB_SCALE * editor.scale(c)
                        with ui.column().classes("gap-0 items-center") as col:
                            img = ui.interactive_image(frame_url(c, vs.t, thumb=True), events=["click"],
                                                       sanitize=False).style(
                                f"width: {editor.camera_size(c)[0] * s:.0f}px")
                            img.on_mouse(lambda _e, c=c: switch_camera(c))
                            img.tooltip(f"{name} (click to edit in this view)")
                            ui.label(name).classes("text-xs").props(f"id=thumb-{name}")
                        views[c] = (col, img)
            for c, (col, img) in views.items():
                col.set_visibility(c != vs.camera)
                if c != vs.camera:
                    p2, _ = editor.points_px(vs.person, vs.t, c)
                    img.set_source(frame_url(c, vs.t, thumb=True))
                    img.set_content(overlay_svg(p2, None, THUMB_SCALE * editor.scale(c), handles=False,
                                                others=editor.others_px(vs.t, c, vs.person), ids=False))
            return
        if not views:  # drag a handle here to move it along the depth axis (its image position kept)
            with others:
                for name, axes, flip_v in (("side", (2, 1), False), ("top", (0, 2), True)):
                    img = ui.interactive_image(events=["mousedown", "mousemove", "mouseup"], cross=False)
                    img.props(f"id={name}-view").style("width: 220px").tooltip(
                        "drag a joint here to move it in depth: a wrist, ankle or neck keeps its image position "
                        "(the elbow or knee bends); a joint on a single bone can only take the depths where its "
                        "pixel's ray meets the bone, and moves in the image as the bone requires (flip: the other "
                        "depth, same pixel)")
                    img.on_mouse(lambda e, name=name, axes=axes, flip_v=flip_v: on_ortho(e, name, axes, flip_v))
                    views[name] = img
        P = cur().positions(vs.t)
        for name, axes, flip_v, title_ in (("side", (2, 1), False, "side: drag = depth (→ far)"),
                                           ("top", (0, 2), True, "top: drag = depth (↑ far)")):
            svg = ortho_view_svg(P, axes, flip=(False, flip_v), title=title_, selected=vs.selected)
            views[name].set_source("data:image/svg+xml;base64," + base64.b64encode(svg.encode()).decode())

    def draw_timeline() -> None:
        session = cur()
        frame_label.set_text(f"frame {int(session.track.frames[vs.t])} ({vs.t + 1}/{T})")
        edited = tuple(session.edited_frames())
        if edited != vs.markers:
            vs.markers = edited
            markers.clear()
            with markers:
                for f in edited:
                    ui.button(str(f), on_click=lambda _e, f=f: goto(f)).props("dense flat size=sm color=orange")
        status.set_text(("read-only: another editor holds this session; " if ws.read_only else "")
                        + f"{len(edited)} frames edited, every edit saved (version {session.version}); last drag "
                        f"preview {vs.last_drag_ms:.1f} ms")

    def draw_disagreement() -> None:
        d = editor.disagreement_px(vs.person, vs.t)
        if d:
            disagreement.set_text("disagreement with each view's detections (mean px over the joints): " + ", ".join(
                f"{n} {'—' if v is None else f'{v:.1f}'}" for n, v in d.items()))
        elif calibrated:
            disagreement.set_text("no cached detections for this session: run `polypose detect` on it to see the "
                                  "disagreement per view")

    def redraw_all(light: bool = False) -> None:
        """Draw everything.

        ``light``: the frame, its overlay and the timeline only (a frame step, play, zoom); the rest follows when
        the stepping pauses.
        """
        follow_window()
        w = window()
        image.style(f"width: {w.width}px")
        image.set_source(frame_url(vs.camera, vs.t))
        header.set_text(title())
        ui.page_title(title())
        draw_overlay()
        draw_timeline()
        if light:
            vs.full_due = time.perf_counter() + 0.15
        else:
            vs.full_due = None
            draw_second()
            draw_disagreement()
            draw_3d()
            draw_others()
            draw_people()
        vs.drawn_version = (vs.person, cur().version)

    def remember() -> None:
        if not vs.playing:
            ws.save_ui_state(vs.person, {"t": vs.t, "camera": vs.camera, "tau": vs.tau, "auto_snap": vs.auto_snap,
                                         "second": vs.second, "follow": vs.follow})

    # --- actions ---------------------------------------------------------------------------------------
    def do(fn: Callable[..., Any], *args: Any) -> Any:
        try:
            out = fn(*args)
        except Exception as exc:  # the editor reports, it does not crash: the log keeps what was done
            ui.notify(str(exc), type="negative")
            return None
        redraw_all()
        return out

    def goto(t: int) -> None:
        vs.t = int(np.clip(t, 0, T - 1))
        if slider.value != vs.t:
            slider.value = vs.t
        redraw_all(light=True)
        remember()

    def switch_camera(c: int) -> None:
        vs.camera = c
        vs.window = None
        if calibrated and cam_sel.value != c:
            cam_sel.value = c
        redraw_all()
        remember()
        ui.run_javascript("document.getElementById('frame-view').scrollIntoView({block: 'nearest'})")

    async def switch_person(q: int) -> None:
        if q == vs.person or vs.busy:
            return
        if not ws.is_open(q):  # the first time: the body is fitted to them (seconds); the page waits, visibly
            vs.busy = True
            busy_text.set_text(f"opening person {q}: fitting the body to their reconstruction …")
            busy.open()
            try:
                await run.io_bound(ws.person, q)
            except Exception as exc:
                ui.notify(str(exc), type="negative")
                return
            finally:
                vs.busy = False
                busy.close()
        vs.person, vs.selected, vs.last_drag = q, None, None
        _restore(vs, ws.ui_state().get("people", {}).get(str(q), {}), T, len(editor.camera_names), keep_t=True)
        ws.current = q
        if calibrated and cam_sel.value != vs.camera:
            cam_sel.value = vs.camera
        redraw_all()
        remember()

    def reset_zoom() -> None:
        vs.window, vs.follow = None, False
        redraw_all(light=True)
        remember()

    def fit_person() -> None:
        vs.follow = True
        redraw_all(light=True)
        remember()

    def on_wheel(e: Any) -> None:
        u, v, dy = (float(e.args.get(k, 0.0)) for k in ("offsetX", "offsetY", "deltaY"))
        fit = editor.whole(vs.camera)
        vs.follow = False
        vs.window = window().zoomed(u, v, 1.25 if dy < 0 else 0.8, editor.camera_size(vs.camera), fit.scale,
                                    MAX_ZOOM)
        redraw_all(light=True)

    def pick_other(x: float, y: float) -> int | None:
        """The other person whose joint is nearest image px (x, y), within 20 display px."""
        best, who = 20 / window().scale, None
        for q, Q in editor.others_px(vs.t, vs.camera, vs.person):
            d = np.linalg.norm(Q - [x, y], axis=-1)
            if np.isfinite(d).any() and np.nanmin(d) < best:
                best, who = float(np.nanmin(d)), q
        return who

    async def on_mouse(e: Any) -> None:
        if vs.busy:
            return
        w = window()
        x, y = w.to_image(e.image_x, e.image_y)
        session = cur()
        track = session.track
        if e.type == "mousedown":
            if vs.mode == "pose":
                p2, _ = editor.points_px(vs.person, vs.t, vs.camera)
                r = handle_radius_px((p2 - [w.x0, w.y0]) * w.scale)
                vs.drag_joint = None if ws.read_only else nearest_handle(p2, x, y, max(18.0, 2 * r) / w.scale)
                if vs.drag_joint is not None and vs.drag_joint != vs.selected:
                    vs.selected = vs.drag_joint
                    draw_others()  # the side and top views show the selection too
                if vs.drag_joint is None:
                    q = pick_other(x, y)
                    if q is not None:
                        await switch_person(q)
                        return
                    vs.pan_from = (e.image_x, e.image_y, w)
            elif vs.mode == "camera" and track.weak is not None and not ws.read_only:
                box = session.box(vs.t)
                vs.drag_box = box_corner(box, x, y, 12 / w.scale) or (
                    "move" if box[0] <= x <= box[2] and box[1] <= y <= box[3] else None)
            else:
                vs.pan_from = (e.image_x, e.image_y, w)
            vs.drag_from = (x, y)
            draw_overlay()
        elif e.type == "mousemove" and vs.pan_from is not None and e.buttons:
            u0, v0, w0 = vs.pan_from  # display px of the element: they do not move with the image shown
            vs.follow = False
            vs.window = w0.panned(e.image_x - u0, e.image_y - v0, editor.camera_size(vs.camera))
            image.set_source(frame_url(vs.camera, vs.t))
            draw_overlay()
        elif e.type == "mousemove" and (vs.drag_joint is not None or vs.drag_box is not None) and e.buttons:
            t0 = time.perf_counter()
            if vs.drag_joint is not None:
                pose = drag_joint(track.model, track.pose(vs.t), track.view(vs.t, vs.camera), vs.drag_joint,
                                  np.array([x, y]), vs.chain)
                draw_overlay(pose)
            else:
                draw_overlay(weak_preview=_box_camera(session, vs, x, y))
            vs.last_drag_ms = (time.perf_counter() - t0) * 1e3
        elif e.type == "mouseup":
            if vs.pan_from is not None:
                vs.pan_from = None
                redraw_all(light=True)
            elif vs.drag_joint is not None:
                j, vs.drag_joint = vs.drag_joint, None
                if np.hypot(x - vs.drag_from[0], y - vs.drag_from[1]) > 0.5:
                    last = vs.last_drag
                    if (track.rig is not None and len(track.rig) > 1 and last is not None and last[0] == vs.t
                            and last[1] == j and last[2] != vs.camera):
                        # the same joint dragged in a second calibrated view: its 3D position from both rays
                        out = do(session.place, vs.t, j, {last[2]: last[3], vs.camera: (x, y)}, None, vs.chain)
                        if out is not None:
                            ui.notify(f"{JOINTS[j]} placed from two views ({editor.camera_names[last[2]]}, "
                                      f"{editor.camera_names[vs.camera]})")
                        vs.last_drag = None
                        return
                    vs.last_drag = (vs.t, j, vs.camera, (x, y))
                    do(session.drag, vs.t, j, [x, y], vs.camera, None, vs.chain)
                    if vs.auto_snap and track.rig is None:
                        out = do(session.snap, vs.t, j, vs.camera)
                        if out is not None and not out[1].applied:
                            ui.notify(f"snap: {out[1].message}", type="info")
                else:
                    draw_overlay()
            elif vs.drag_box is not None:
                kind, vs.drag_box = vs.drag_box, None
                dx, dy = x - vs.drag_from[0], y - vs.drag_from[1]
                if kind == "move":
                    do(session.move_box, vs.t, dx, dy)
                else:
                    do(session.scale_box, vs.t, kind, dx, dy)

    async def propagate() -> None:
        tau = vs.tau
        ui.notify(f"propagating frame {vs.t}'s correction to the next {tau} frames …")
        try:  # off the event loop: the editor stays responsive
            out = await run.io_bound(cur().propagate, vs.t, tau, None, vs.camera)
        except Exception as exc:
            ui.notify(str(exc), type="negative")
            return
        ui.notify(propagation_notice(out.details, out.ms), multi_line=True, timeout=10000)
        notice.set_text(propagation_notice(out.details, out.ms))
        redraw_all()

    def flip() -> None:
        if vs.selected is None:
            ui.notify("select a joint first (click its handle)", type="warning")
            return
        do(cur().flip, vs.t, vs.selected, vs.camera, None, vs.chain)

    def on_ortho(e: Any, name: str, axes: tuple[int, int], flip_v: bool) -> None:
        session = cur()
        P = session.positions(vs.t)
        uv = ortho_uv(P, axes, flip=(False, flip_v))
        value = e.image_x if axes[0] == 2 else e.image_y  # the depth axis of this view (model z)
        depth = ortho_coordinate(P, 2, value, flip=flip_v and axes[1] == 2)
        if e.type == "mousedown":
            j = nearest_handle(uv, e.image_x, e.image_y, 12)
            vs.ortho_drag = (name, j) if j is not None else None
            vs.selected = j if j is not None else vs.selected
            draw_overlay()
            draw_others()
        elif e.type == "mousemove" and vs.ortho_drag is not None and vs.ortho_drag[0] == name and e.buttons:
            t0 = time.perf_counter()  # the live preview in the frame (the side view redraws on release)
            draw_overlay(session.preview_depth(vs.t, vs.ortho_drag[1], depth, vs.camera, vs.chain))
            vs.last_drag_ms = (time.perf_counter() - t0) * 1e3
        elif e.type == "mouseup" and vs.ortho_drag is not None and vs.ortho_drag[0] == name:
            j = vs.ortho_drag[1]
            vs.ortho_drag = None
            do(session.drag_depth, vs.t, j, depth, vs.camera, None, vs.chain)

    async def export() -> None:
        n = ui.notification("exporting: the reconstruction, TRC and BVH …", spinner=True, timeout=None)
        try:  # in a worker process: the page keeps answering while the BVH is fitted
            paths = await run.cpu_bound(write_exports, edited_reconstruction(ws), ws.folder / "exports")
        except Exception as exc:
            n.message, n.type, n.spinner, n.timeout = f"export failed: {exc}", "negative", False, 10
            return
        n.message, n.type, n.spinner, n.timeout = (f"exported {len(paths)} files to {ws.folder / 'exports'}",
                                                   "positive", False, 6)
        status.set_text("exported: " + ", ".join(Path(p).name for p in paths))

    def apply_shape() -> None:
        vals = {k: float(s.value) for k, s in sliders.items()}
        do(cur().set_shape, Shape(**vals))

    def rotate() -> None:
        deg = np.array([float(rot[a].value) for a in "xyz"])
        do(cur().rotate, vs.t, int(joint_sel.value), np.radians(deg))

    def on_key(e: Any) -> None:
        if not e.action.keydown:
            return
        if e.key.space:
            toggle_play()
        elif e.key.arrow_left:
            goto(vs.t - 1)
        elif e.key.arrow_right:
            goto(vs.t + 1)
        elif e.key.name.lower() == "z" and (e.modifiers.ctrl or e.modifiers.meta):
            session = cur()
            do(session.redo if e.modifiers.shift else session.undo)

    def toggle_play() -> None:
        vs.playing = not vs.playing
        vs.play_from = (time.perf_counter(), vs.t)
        play.props(f"icon={'pause' if vs.playing else 'play_arrow'}")
        if not vs.playing:
            redraw_all()
            remember()

    def tick() -> None:
        if vs.playing:  # at the video's rate: the frame the clock says, frames skipped when drawing is slower
            t_wall, t_start = vs.play_from
            t = (t_start + int((time.perf_counter() - t_wall) * editor.ws.fps)) % T
            if t != vs.t:
                goto(t)
        elif (vs.person, cur().version) != vs.drawn_version or _reloaded(cur()):
            redraw_all()  # another tab (or, read-only, the editor holding the session) changed it
        elif vs.full_due is not None and time.perf_counter() >= vs.full_due:
            redraw_all()

    def set_mode(e: Any) -> None:
        if e.value == "camera" and calibrated:
            mode_note.set_text("camera mode moves a monocular video's weak-perspective camera; this rig is "
                               "calibrated, its cameras are fixed — edit the pose (drag joints, in two views to "
                               "place them)")
            mode.value = vs.mode  # back to the mode it was in (this handler runs again: the note stays)
            return
        if e.value != vs.mode:
            mode_note.set_text("")
        vs.mode = e.value
        draw_overlay()

    def set_tau(e: Any) -> None:
        vs.tau = int(e.value) if e.value is not None else 0
        remember()

    def set_snap(e: Any) -> None:
        vs.auto_snap = bool(e.value)
        remember()

    def set_second(c: Any = None, width: Any = None) -> None:
        if c is not None:
            vs.second = int(c)
        if width is not None:
            vs.second_width = int(width)
        draw_second()
        remember()

    if ws.read_only:
        for b in edits:
            b.disable()
    image.on_mouse(on_mouse)
    image.on("wheel.prevent", on_wheel, ["offsetX", "offsetY", "deltaY"])
    fit_btn.on_click(fit_person)
    slider.on_value_change(lambda e: goto(int(e.value)) if int(e.value) != vs.t else None)
    mode.on_value_change(set_mode)
    chain_box.on_value_change(lambda e: setattr(vs, "chain", bool(e.value)))
    snap_box.on_value_change(set_snap)
    tau_in.on_value_change(set_tau)
    if calibrated:
        cam_sel.on_value_change(lambda e: switch_camera(int(e.value)) if int(e.value) != vs.camera else None)
        if len(editor.camera_names) > 1:
            second_sel.on_value_change(lambda e: set_second(c=e.value))
            second_w.on_value_change(lambda e: set_second(width=e.value))
    play.on_click(toggle_play)
    ui.keyboard(on_key=on_key)
    ui.timer(0.04, tick)
    redraw_all()


def _restore(vs: ViewState, saved: dict[str, Any], n_frames: int, n_cams: int, keep_t: bool = False) -> None:
    """A tab's view of a person as it was left (``ui.json``), values out of range ignored."""
    def get(key: str, lo: int, hi: int, default: int) -> int:
        v = saved.get(key)
        return int(v) if isinstance(v, int | float) and lo <= int(v) < hi else default

    if not keep_t:
        vs.t = get("t", 0, n_frames, vs.t)
    vs.camera = get("camera", 0, n_cams, vs.camera)
    vs.second = get("second", 0, n_cams, min(1, n_cams - 1))
    vs.tau = get("tau", 0, 61, vs.tau)
    vs.auto_snap = bool(saved.get("auto_snap", vs.auto_snap))
    vs.follow = bool(saved.get("follow", False))
    vs.window = None


def _reloaded(session: EditSession) -> bool:
    """Read-only: re-read the log when the editor holding it changed it (True if it did)."""
    if not session.log.read_only or session.log.version == session.version:
        return False
    session.reload()
    return True


def _other_positions(editor: Editor, vs: ViewState) -> list[tuple[int, np.ndarray]]:
    """(id, (25, 3) world m) of the other people in frame index t (for the 3D view)."""
    from ..body.fit import body_points

    src = editor.ws.source
    if src is None:
        return []
    out = []
    for k, q in enumerate(int(i) for i in src.person_ids):
        if q == vs.person:
            continue
        P = editor.session(q).positions(vs.t) if editor.ws.is_open(q) else body_points(src.points_3d[vs.t, k],
                                                                                          src.skeleton)
        out.append((q, np.asarray(P, float)))
    return out


def propagation_notice(details: dict[str, Any], ms: float) -> str:
    """What a propagation did, in one line.

    Frames changed, refused, the 2D error against the frames' detections before → after per frame (mean over the
    handles detected).
    """
    frames, refused = details.get("frames", []), details.get("refused", [])
    if not frames and not refused:
        return details.get("message", "nothing propagated")
    before, after = details.get("detection_error_before_px", []), details.get("detection_error_after_px", [])
    window = sorted([*frames, *refused])
    per = ", ".join(f"{t}: {b:.1f}→{a:.1f}" for t, b, a in zip(window, before, after, strict=False)
                    if np.isfinite(b))
    text = f"propagated to {len(frames)} frame{'s' if len(frames) != 1 else ''} ({ms:.0f} ms)"
    if refused:
        text += (f"; left frame{'s' if len(refused) > 1 else ''} {', '.join(str(t) for t in refused)} unchanged "
                 "(would have ended farther from the detections)")
    if details.get("stopped_before") is not None:
        text += f"; stopped before frame {details['stopped_before']} (edited by hand)"
    return text + (f"; mean 2D px to the detections (the joints you moved: where you put them), frame index: "
                   f"before→after {per}" if per else "")


def _box_camera(session: Any, vs: ViewState, x: float, y: float) -> Any:
    """The camera-mode preview: the weak camera after dragging the box (or a corner) to (x, y)."""
    cam = session.track.weak_camera(vs.t)
    dx, dy = x - vs.drag_from[0], y - vs.drag_from[1]
    if vs.drag_box is None or vs.drag_box == "move":
        return drag_box(cam, dx, dy)
    try:
        return scale_box(cam, session.box(vs.t), vs.drag_box, dx, dy)
    except ValueError:
        return cam


def serve(ws: EditWorkspace, host: str = "127.0.0.1", port: int = 8765, token: str | None = None,
          show: bool = False, lock: EditLock | None = None) -> None:
    """Run the editor until interrupted (``token`` is required unless ``host`` is a loopback address).

    On exit (Ctrl-C included) every session's log is checkpointed and closed, then ``lock`` released.
    """
    from nicegui import app, ui
    from nicegui import run as nicegui_run

    # the export's worker process: spawned, not forked (a fork of this threaded server can hang in a worker's
    # first numeric call)
    nicegui_run.process_pool_start_method = "spawn"
    build_app(Editor(ws), token)
    if lock is not None:
        app.on_shutdown(lock.release)
    ui.run(host=host, port=port, reload=False, show=show, title="polypose edit", uvicorn_logging_level="warning",
           favicon="🦴")
