"""The browser editor (iPose §4, Fig. 2) on NiceGUI: UI only; every change goes through ``EditSession``.

Layout: the frame with the projected body (grey point cloud, bones, coloured handles for the 15 movable joints)
on the left; on the right the 3D view (orbit, zoom), the other viewpoints (the rig's other cameras with the
current pose reprojected, or fixed side and top views for a single video), the panel (mode camera / shape / pose,
undo / redo, auto-snap, propagation with τ, export), shape sliders and the rotation widget; below, the timeline
with play / scrub and markers on edited frames. Keys: space play, ←/→ frames, ctrl-z undo, ctrl-shift-z redo.

Serving: frames come from ``/polypose/frame/<camera>/<index>.jpg``, decoded from the session's videos (no file of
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
from typing import Any
from urllib.parse import parse_qs

import cv2
import numpy as np

from ..body.model import JOINTS, PARENTS, Shape
from ..body.surface import sample_surface
from ..edit.camera_mode import drag_box, scale_box
from ..edit.pose import HANDLES, Pose, drag_joint
from ..edit.views import WeakView
from .render import box_corner, nearest_handle, ortho_coordinate, ortho_uv, ortho_view_svg, overlay_svg
from .sessions import OpenedSession

MAX_BODY_BYTES = 1 << 20
DISPLAY_HEIGHT_PX = 860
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
    """One browser tab's UI state (the edits themselves live in the session)."""

    t: int = 0
    camera: int = 0
    mode: str = "pose"
    selected: int | None = None
    drag_joint: int | None = None
    drag_box: str | None = None  # "move" or a corner
    drag_from: tuple[float, float] = (0.0, 0.0)
    auto_snap: bool = True
    tau: int = 5
    playing: bool = False
    last_drag_ms: float = 0.0
    chain: bool = False  # drags move the joints below the dragged one with it (the limb follows)
    last_drag: tuple[int, int, int, tuple[float, float]] | None = None  # (t, joint, camera, px) of the last drag
    ortho_drag: tuple[str, int] | None = None  # ("side" | "top", joint) while a depth handle is held


class Editor:
    """The editor's server side for one opened editing session."""

    def __init__(self, opened: OpenedSession) -> None:
        self.opened = opened
        self.session = opened.session
        track = self.session.track
        w, h = (track.image_size if track.rig is None else track.rig[0].image_size)
        self.image_size = (int(w), int(h))

    # --- data for the UI and the API -----------------------------------------------------------------
    def scale(self, camera: int) -> float:
        """Display pixels per image pixel of ``camera`` (frames are shown at most DISPLAY_HEIGHT_PX tall)."""
        h = self.camera_size(camera)[1]
        return min(1.0, DISPLAY_HEIGHT_PX / h)

    def camera_size(self, camera: int) -> tuple[int, int]:
        """(w, h) px of ``camera``'s images."""
        track = self.session.track
        if track.rig is None:
            return self.image_size
        w, h = track.rig[camera].image_size
        return int(w), int(h)

    def frame_jpeg(self, camera: int, t: int, scale: float | None = None) -> bytes:
        """Frame index t of ``camera`` as JPEG at display scale (or ``scale``)."""
        rgb = self.opened.frames_rgb.rgb(t, camera)
        s = self.scale(camera) if scale is None else scale
        img = cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else rgb
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return bytes(buf)

    def state_json(self, t: int, camera: int = 0) -> dict[str, Any]:
        """The current pose of frame index t as plain JSON values (``/polypose/api/state``)."""
        track = self.session.track
        P = self.session.positions(t)
        bones = np.linalg.norm(P[1:24] - P[PARENTS[1:]], axis=-1)
        return {"version": self.session.version, "frame_index": t, "frame": int(track.frames[t]),
                "n_frames": track.n_frames, "joints": list(JOINTS) + ["head_top"], "positions_m": P.tolist(),
                "bone_lengths_m": bones.tolist(), "handles": [JOINTS[j] for j in HANDLES],
                "handles_px": self.session.handles_px(t, camera).tolist(),
                "edited_frames": self.session.edited_frames(), "shape": vars(track.shape),
                "weak": None if track.weak is None else track.weak[t].tolist(),
                "detections_px": self._detections_px(t, camera)}

    def _detections_px(self, t: int, camera: int) -> list[list[float | None]] | None:
        """The detector's positions of the handles in frame index t (``HANDLES`` order; None where missing)."""
        media = self.session.media
        det = media.handle_detections_px(camera) if media is not None else None
        if det is None:
            return None
        return [[None if not np.isfinite(v) else float(v) for v in row] for row in det[t]]

    def points_px(self, t: int, camera: int, pose: Pose | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Body points (25, 2) and surface samples (M, 2) in image px for frame t (a preview pose if given)."""
        track = self.session.track
        P = (pose or track.pose(t)).fk(track.model)[0]
        view = track.view(t, camera)
        cloud, _ = sample_surface(P, track.shape.height_m, 24)
        return view.project(P), view.project(cloud)

    def export(self) -> list[str]:
        """Write the corrected reconstruction (JSON), TRC and BVH into the session's ``exports/``; their paths."""
        from ..io.export import write_bvh_people, write_trc
        from ..io.reconstruction import write_reconstruction

        out = self.opened.folder / "exports"
        out.mkdir(parents=True, exist_ok=True)
        recon = self.session.track.to_reconstruction()
        paths = [write_reconstruction(recon, out / "reconstruction.json")]
        paths += write_trc(recon, out / "edited.trc", axes="zup" if self.session.track.rig is None else "yup")
        paths += write_bvh_people(recon, out / "edited.bvh")
        return [str(p) for p in paths]


def build_app(editor: Editor, token: str | None) -> Any:
    """Register the page and the routes on NiceGUI's app; returns it."""
    from fastapi import HTTPException, Response
    from nicegui import app, run, ui

    app.add_middleware(GuardMiddleware, token=token)
    T = editor.session.track.n_frames
    n_cams = len(editor.opened.camera_names)

    def check(t: int, camera: int) -> None:
        if not (0 <= t < T) or not (0 <= camera < n_cams):
            raise HTTPException(404, f"frame index 0..{T - 1}, camera 0..{n_cams - 1}")

    @app.get("/polypose/frame/{camera}/{t}.jpg")
    def frame(camera: int, t: int, thumb: int = 0) -> Response:
        check(t, camera)
        data = editor.frame_jpeg(camera, t, 0.25 * editor.scale(camera) if thumb else None)
        return Response(data, media_type="image/jpeg", headers={"Cache-Control": "max-age=3600"})

    @app.get("/polypose/api/state")
    def state(t: int = 0, camera: int = 0) -> Response:
        check(t, camera)
        return Response(json.dumps(editor.state_json(t, camera)), media_type="application/json")

    @ui.page("/")
    def page() -> None:
        _page(editor, ui, run)

    return app


def _page(editor: Editor, ui: Any, run: Any) -> None:
    session = editor.session
    track0 = session.track
    vs = ViewState()
    T = track0.n_frames
    ui.page_title("polypose edit")
    ui.label(editor.opened.description).classes("text-sm text-gray-600")

    def sc() -> float:
        return editor.scale(vs.camera)

    def frame_url(camera: int, t: int, thumb: bool = False) -> str:
        return f"/polypose/frame/{camera}/{t}.jpg" + ("?thumb=1" if thumb else "")

    with ui.row().classes("w-full no-wrap items-start"):
        with ui.column():
            # sanitize=False: the overlay is generated here from numbers and fixed names only (no user text);
            # DOMPurify on every drag update would cost the round trip
            image = ui.interactive_image(frame_url(0, 0), events=["mousedown", "mousemove", "mouseup"],
                                         cross=False, sanitize=False)
            image.style(f"width: {editor.camera_size(0)[0] * sc():.0f}px")
            image.props("id=frame-view")
            with ui.row().classes("items-center w-full"):
                play = ui.button(icon="play_arrow").props("id=play dense")
                slider = ui.slider(min=0, max=T - 1, value=0).props("label-always").classes("w-96")
                frame_label = ui.label()
            markers = ui.row().classes("gap-1")
            status = ui.label().classes("text-xs text-gray-500").props("id=status")
            notice = ui.label().classes("text-xs text-gray-700").props("id=propagation-notice").style(
                "max-width: 600px")
        with ui.column().classes("gap-2"):
            with ui.row().classes("items-center"):
                mode = ui.toggle(["camera", "shape", "pose"], value="pose").props("id=mode")
                ui.button("undo", on_click=lambda: do(session.undo)).props("id=undo dense")
                ui.button("redo", on_click=lambda: do(session.redo)).props("id=redo dense")
            with ui.row().classes("items-center"):
                chain_box = ui.checkbox("limb follows", value=False).props("id=chain").tooltip(
                    "a dragged joint carries the joints below it (off: the paper's ring / two-bone constraints "
                    "keep them)")
                ui.button("flip", on_click=lambda: flip()).props("id=flip dense").tooltip(
                    "the selected joint to the other side of its ring or sphere: same image position, the other "
                    "depth")
            with ui.row().classes("items-center"):
                snap_box = ui.checkbox("auto-snap", value=True).props("id=auto-snap")
                tau_in = ui.number("τ frames", value=5, min=0, max=60, step=1).props("dense id=tau").classes("w-24")
                ui.button("propagate", on_click=lambda: propagate()).props("id=propagate dense")
                ui.button("export", on_click=lambda: export()).props("id=export dense")
            scene = ui.scene(width=380, height=300, grid=(4, 8)).props("id=scene3d")
            scene.move_camera(x=0.6, y=-2.2, z=1.4, look_at_x=0.0, look_at_y=0.0, look_at_z=0.85)
            others = ui.row().classes("gap-1")
            with ui.expansion("shape", value=False).classes("w-96"):
                sliders: dict[str, Any] = {}
                for name, lo, hi in (("height_m", 1.2, 2.2), ("leg_scale", 0.7, 1.3), ("arm_scale", 0.7, 1.3),
                                     ("torso_scale", 0.7, 1.3), ("shoulder_width_m", 0.2, 0.55),
                                     ("hip_width_m", 0.1, 0.4)):
                    ui.label(name).classes("text-xs")
                    sliders[name] = ui.slider(min=lo, max=hi, step=0.005,
                                              value=float(getattr(track0.shape, name) or 0)).props("label")
                ui.button("apply shape", on_click=lambda: apply_shape()).props("id=apply-shape dense")
            with ui.expansion("rotate joint (3D widget)", value=False).classes("w-96"):
                joint_sel = ui.select({j: JOINTS[j] for j in range(24)}, value=JOINTS.index("left_elbow"))
                rot = {a: ui.slider(min=-45, max=45, step=1, value=0).props("label") for a in "xyz"}
                ui.button("rotate", on_click=lambda: rotate()).props("id=rotate dense")

    # --- drawing -----------------------------------------------------------------------------------------
    def draw_overlay(pose: Pose | None = None, weak_preview: Any = None) -> None:
        track = session.track
        if weak_preview is not None:
            P = track.pose(vs.t).fk(track.model)[0]
            cloud, _ = sample_surface(P, track.shape.height_m, 24)
            view = WeakView(weak_preview)
            p2, c2 = view.project(P), view.project(cloud)
        else:
            p2, c2 = editor.points_px(vs.t, vs.camera, pose)
        box = None
        if vs.mode == "camera" and track.weak is not None:
            box = np.array([*np.nanmin(p2, 0), *np.nanmax(p2, 0)])
        image.set_content(overlay_svg(p2, c2, sc(), vs.selected, box, handles=vs.mode == "pose"))

    def draw_3d() -> None:
        track = session.track
        P = session.positions(vs.t)
        Q = P - P[0]
        if track.rig is None:  # camera-aligned model frame → z up for the viewer
            Q = np.stack([Q[:, 0], Q[:, 2], -Q[:, 1]], axis=-1)
        Q[:, 2] -= np.nanmin(Q[:, 2])  # feet on the grid
        scene.clear()
        with scene:
            for j in range(1, 25):
                p = JOINTS.index("head") if j == 24 else int(PARENTS[j])
                scene.line(Q[p].tolist(), Q[j].tolist()).material("#26a69a")
            for j in HANDLES:
                scene.sphere(0.035).move(*Q[j].tolist()).material("#ff7043" if j == vs.selected else "#ffca28")

    def draw_others() -> None:
        others.clear()
        track = session.track
        with others:
            if track.rig is not None and len(track.rig) > 1:
                for c, name in enumerate(editor.opened.camera_names):
                    if c == vs.camera:
                        continue
                    s = 0.25 * editor.scale(c)
                    p2, _ = editor.points_px(vs.t, c)
                    img = ui.interactive_image(frame_url(c, vs.t, thumb=True), content=overlay_svg(
                        p2, None, s, handles=False), events=["click"], sanitize=False).style(
                        f"width: {editor.camera_size(c)[0] * s:.0f}px")
                    img.on_mouse(lambda _e, c=c: switch_camera(c))
                    img.tooltip(f"{name} (click to edit in this view)")
            else:  # drag a handle here to move it along the depth axis (its image position kept)
                P = session.positions(vs.t)
                for name, axes, flip_v, title in (("side", (2, 1), False, "side: drag = depth (→ far)"),
                                                  ("top", (0, 2), True, "top: drag = depth (↑ far)")):
                    svg = ortho_view_svg(P, axes, flip=(False, flip_v), title=title, selected=vs.selected)
                    img = ui.interactive_image("data:image/svg+xml;base64," + base64.b64encode(svg.encode()).decode(),
                                               events=["mousedown", "mousemove", "mouseup"], cross=False)
                    img.props(f"id={name}-view").style("width: 220px").tooltip(
                        "drag a joint here to move it in depth: a wrist, ankle or neck keeps its image position "
                        "(the elbow or knee bends); a joint on a single bone can only take the depths where its "
                        "pixel's ray meets the bone, and moves in the image as the bone requires (flip: the other "
                        "depth, same pixel)")
                    img.on_mouse(lambda e, name=name, axes=axes, flip_v=flip_v: on_ortho(e, name, axes, flip_v))

    def draw_timeline() -> None:
        frame_label.set_text(f"frame {int(session.track.frames[vs.t])} ({vs.t + 1}/{T})")
        markers.clear()
        with markers:
            for f in session.edited_frames():
                ui.button(str(f), on_click=lambda _e, f=f: goto(f)).props("dense flat size=sm color=orange")
        status.set_text(f"version {session.version}; last drag update {vs.last_drag_ms:.1f} ms")

    def redraw_all() -> None:
        image.set_source(frame_url(vs.camera, vs.t))
        draw_overlay()
        draw_3d()
        draw_others()
        draw_timeline()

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
        redraw_all()

    def switch_camera(c: int) -> None:
        vs.camera = c
        image.style(f"width: {editor.camera_size(c)[0] * sc():.0f}px")
        redraw_all()

    def on_mouse(e: Any) -> None:
        x, y = e.image_x / sc(), e.image_y / sc()
        track = session.track
        if e.type == "mousedown":
            if vs.mode == "pose":
                p2, _ = editor.points_px(vs.t, vs.camera)
                vs.drag_joint = nearest_handle(p2, x, y, 18 / sc())
                if vs.drag_joint is not None and vs.drag_joint != vs.selected:
                    vs.selected = vs.drag_joint
                    draw_others()  # the side and top views show the selection too
            elif vs.mode == "camera" and track.weak is not None:
                box = session.box(vs.t)
                vs.drag_box = box_corner(box, x, y, 12 / sc()) or (
                    "move" if box[0] <= x <= box[2] and box[1] <= y <= box[3] else None)
            vs.drag_from = (x, y)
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
            if vs.drag_joint is not None:
                j, vs.drag_joint = vs.drag_joint, None
                if np.hypot(x - vs.drag_from[0], y - vs.drag_from[1]) > 0.5:
                    last = vs.last_drag
                    if (track.rig is not None and len(track.rig) > 1 and last is not None and last[0] == vs.t
                            and last[1] == j and last[2] != vs.camera):
                        # the same joint dragged in a second calibrated view: its 3D position from both rays
                        out = do(session.place, vs.t, j, {last[2]: last[3], vs.camera: (x, y)}, None, vs.chain)
                        if out is not None:
                            ui.notify(f"{JOINTS[j]} placed from two views ({editor.opened.camera_names[last[2]]}, "
                                      f"{editor.opened.camera_names[vs.camera]})")
                        vs.last_drag = None
                        return
                    vs.last_drag = (vs.t, j, vs.camera, (x, y))
                    do(session.drag, vs.t, j, [x, y], vs.camera, None, vs.chain)
                    if vs.auto_snap and session.track.rig is None:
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
        tau = int(tau_in.value if tau_in.value is not None else 5)
        ui.notify(f"propagating frame {vs.t}'s correction to the next {tau} frames …")
        try:  # off the event loop: the editor stays responsive
            out = await run.io_bound(session.propagate, vs.t, tau, None, vs.camera)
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
        do(session.flip, vs.t, vs.selected, vs.camera, None, vs.chain)

    def on_ortho(e: Any, name: str, axes: tuple[int, int], flip_v: bool) -> None:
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

    def export() -> None:
        try:
            paths = editor.export()
        except Exception as exc:
            ui.notify(str(exc), type="negative")
            return
        ui.notify("exported: " + ", ".join(paths), multi_line=True, timeout=8000)
        status.set_text("exported: " + ", ".join(paths))

    def apply_shape() -> None:
        vals = {k: float(s.value) for k, s in sliders.items()}
        do(session.set_shape, Shape(**vals))

    def rotate() -> None:
        deg = np.array([float(rot[a].value) for a in "xyz"])
        do(session.rotate, vs.t, int(joint_sel.value), np.radians(deg))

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
            do(session.redo if e.modifiers.shift else session.undo)

    def toggle_play() -> None:
        vs.playing = not vs.playing
        play.props(f"icon={'pause' if vs.playing else 'play_arrow'}")

    def tick() -> None:
        if vs.playing:
            goto((vs.t + 1) % T)

    image.on_mouse(on_mouse)
    slider.on_value_change(lambda e: goto(int(e.value)) if int(e.value) != vs.t else None)
    def set_mode(e: Any) -> None:
        vs.mode = e.value
        draw_overlay()

    mode.on_value_change(set_mode)
    chain_box.on_value_change(lambda e: setattr(vs, "chain", bool(e.value)))
    snap_box.on_value_change(lambda e: setattr(vs, "auto_snap", bool(e.value)))
    play.on_click(toggle_play)
    ui.keyboard(on_key=on_key)
    ui.timer(0.2, tick)
    redraw_all()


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


def serve(opened: OpenedSession, host: str = "127.0.0.1", port: int = 8765, token: str | None = None,
          show: bool = False) -> None:
    """Run the editor until interrupted (``token`` is required unless ``host`` is a loopback address)."""
    from nicegui import ui

    build_app(Editor(opened), token)
    ui.run(host=host, port=port, reload=False, show=show, title="polypose edit", uvicorn_logging_level="warning",
           favicon="🦴")
