"""What an editor tab does on its events (:class:`PageActions`, the middle of :class:`~.page.EditorPage`'s parts).

Drags, clicks, keys, the timeline, zoom and pan, person and camera switches, propagation, export.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from nicegui import run, ui

from ..body.model import JOINTS, Shape
from ..edit.pose import drag_joint
from .export import edited_reconstruction
from .page_draw import PageDrawing
from .page_state import MAX_ZOOM, box_camera, propagation_notice, reloaded, restore_view_state
from .render import (
    box_corner,
    handle_radius_px,
    nearest_handle,
    ortho_coordinate,
    ortho_uv,
)


class PageActions(PageDrawing):
    """The actions one tab's events call."""

    def _remember(self) -> None:
        vs = self.vs
        if not vs.playing:
            self.ws.save_ui_state(vs.person, {"t": vs.t, "camera": vs.camera, "tau": vs.tau, "auto_snap": vs.auto_snap,
                                         "second": vs.second, "follow": vs.follow})

    def _do(self, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            out = fn(*args)
        except Exception as exc:  # the editor reports, it does not crash: the log keeps what was done
            ui.notify(str(exc), type="negative")
            return None
        self._redraw_all()
        return out

    def _goto(self, t: int) -> None:
        vs = self.vs
        vs.t = int(np.clip(t, 0, self.n_frames - 1))
        if self.slider.value != vs.t:
            self.slider.value = vs.t
        self._redraw_all(light=True)  # remembered with the full redraw when the stepping pauses (not per step)

    def _switch_camera(self, c: int) -> None:
        self.vs.camera = c
        self.vs.window = None
        if self.calibrated and self.cam_sel.value != c:
            self.cam_sel.value = c
        self._redraw_all()
        self._remember()
        ui.run_javascript("document.getElementById('frame-view').scrollIntoView({block: 'nearest'})")

    async def _switch_person(self, q: int) -> None:
        vs = self.vs
        if q == vs.person or vs.busy:
            return
        if not self.ws.is_open(q):  # the first time: the body is fitted to them (seconds); the page waits, visibly
            vs.busy = True
            self.busy_text.set_text(f"opening person {q}: fitting the body to their reconstruction …")
            self.busy.open()
            try:
                await run.io_bound(self.ws.person, q)
            except Exception as exc:
                ui.notify(str(exc), type="negative")
                return
            finally:
                vs.busy = False
                self.busy.close()
        vs.person, vs.selected, vs.last_drag = q, None, None
        saved = self.ws.ui_state().get("people", {}).get(str(q), {})
        restore_view_state(vs, saved, self.n_frames, len(self.editor.camera_names), keep_t=True)
        self.ws.current = q
        if self.calibrated and self.cam_sel.value != vs.camera:
            self.cam_sel.value = vs.camera
        self._redraw_all()
        self._remember()

    def _reset_zoom(self) -> None:
        self.vs.window, self.vs.follow = None, False
        self._redraw_all(light=True)
        self._remember()

    def _fit_person(self) -> None:
        self.vs.follow = True
        self._redraw_all(light=True)
        self._remember()

    def _on_wheel(self, e: Any) -> None:
        vs = self.vs
        u, v, dy = (float(e.args.get(k, 0.0)) for k in ("offsetX", "offsetY", "deltaY"))
        fit = self.editor.whole(vs.camera)
        vs.follow = False
        vs.window = self._window().zoomed(u, v, 1.25 if dy < 0 else 0.8, self.editor.camera_size(vs.camera), fit.scale,
                                    MAX_ZOOM)
        self._redraw_all(light=True)

    def _pick_other(self, x: float, y: float) -> int | None:
        """The other person whose joint is nearest image px (x, y), within 20 display px."""
        vs = self.vs
        best, who = 20 / self._window().scale, None
        for q, Q in self.editor.others_px(vs.t, vs.camera, vs.person):
            d = np.linalg.norm(Q - [x, y], axis=-1)
            if np.isfinite(d).any() and np.nanmin(d) < best:
                best, who = float(np.nanmin(d)), q
        return who

    async def _on_mouse(self, e: Any) -> None:
        vs = self.vs
        editor = self.editor
        if vs.busy:
            return
        w = self._window()
        x, y = w.to_image(e.image_x, e.image_y)
        session = self._cur()
        track = session.track
        if e.type == "mousedown":
            if vs.mode == "pose":
                p2, _ = editor.points_px(vs.person, vs.t, vs.camera)
                r = handle_radius_px((p2 - [w.x0, w.y0]) * w.scale)
                vs.drag_joint = None if self.ws.read_only else nearest_handle(p2, x, y, max(18.0, 2 * r) / w.scale)
                if vs.drag_joint is not None and vs.drag_joint != vs.selected:
                    vs.selected = vs.drag_joint
                    self._draw_others()  # the side and top views show the selection too
                if vs.drag_joint is None:
                    q = self._pick_other(x, y)
                    if q is not None:
                        await self._switch_person(q)
                        return
                    vs.pan_from = (e.image_x, e.image_y, w)
            elif vs.mode == "camera" and track.weak is not None and not self.ws.read_only:
                box = session.box(vs.t)
                vs.drag_box = box_corner(box, x, y, 12 / w.scale) or (
                    "move" if box[0] <= x <= box[2] and box[1] <= y <= box[3] else None)
            else:
                vs.pan_from = (e.image_x, e.image_y, w)
            vs.drag_from = (x, y)
            self._draw_overlay()
        elif e.type == "mousemove" and vs.pan_from is not None and e.buttons:
            u0, v0, w0 = vs.pan_from  # display px of the element: they do not move with the image shown
            vs.follow = False
            vs.window = w0.panned(e.image_x - u0, e.image_y - v0, editor.camera_size(vs.camera))
            self.image.set_source(self._frame_url(vs.camera, vs.t))
            self._draw_overlay()
        elif e.type == "mousemove" and (vs.drag_joint is not None or vs.drag_box is not None) and e.buttons:
            t0 = time.perf_counter()
            if vs.drag_joint is not None:
                pose = drag_joint(track.model, track.pose(vs.t), track.view(vs.t, vs.camera), vs.drag_joint,
                                  np.array([x, y]), vs.chain)
                self._draw_overlay(pose)
            else:
                self._draw_overlay(weak_preview=box_camera(session, vs, x, y))
            vs.last_drag_ms = (time.perf_counter() - t0) * 1e3
        elif e.type == "mouseup":
            if vs.pan_from is not None:
                vs.pan_from = None
                self._redraw_all(light=True)
            elif vs.drag_joint is not None:
                j, vs.drag_joint = vs.drag_joint, None
                if np.hypot(x - vs.drag_from[0], y - vs.drag_from[1]) > 0.5:
                    last = vs.last_drag
                    if (track.rig is not None and len(track.rig) > 1 and last is not None and last[0] == vs.t
                            and last[1] == j and last[2] != vs.camera):
                        # the same joint dragged in a second calibrated view: its 3D position from both rays
                        out = self._do(session.place, vs.t, j, {last[2]: last[3], vs.camera: (x, y)}, None, vs.chain)
                        if out is not None:
                            ui.notify(f"{JOINTS[j]} placed from two views ({editor.camera_names[last[2]]}, "
                                      f"{editor.camera_names[vs.camera]})")
                        vs.last_drag = None
                        return
                    vs.last_drag = (vs.t, j, vs.camera, (x, y))
                    self._do(session.drag, vs.t, j, [x, y], vs.camera, None, vs.chain)
                    if vs.auto_snap and track.rig is None:
                        out = self._do(session.snap, vs.t, j, vs.camera)
                        if out is not None and not out[1].applied:
                            ui.notify(f"snap: {out[1].message}", type="info")
                else:
                    self._draw_overlay()
            elif vs.drag_box is not None:
                kind, vs.drag_box = vs.drag_box, None
                dx, dy = x - vs.drag_from[0], y - vs.drag_from[1]
                if kind == "move":
                    self._do(session.move_box, vs.t, dx, dy)
                else:
                    self._do(session.scale_box, vs.t, kind, dx, dy)

    async def _propagate(self) -> None:
        vs = self.vs
        tau = vs.tau
        ui.notify(f"propagating frame {vs.t}'s correction to the next {tau} frames …")
        try:  # off the event loop: the editor stays responsive
            out = await run.io_bound(self._cur().propagate, vs.t, tau, None, vs.camera)
        except Exception as exc:
            ui.notify(str(exc), type="negative")
            return
        if out is None:  # the server is shutting down
            return
        ui.notify(propagation_notice(out.details, out.ms), multi_line=True, timeout=10000)
        self.notice.set_text(propagation_notice(out.details, out.ms))
        self._redraw_all()

    def _flip(self) -> None:
        vs = self.vs
        if vs.selected is None:
            ui.notify("select a joint first (click its handle)", type="warning")
            return
        self._do(self._cur().flip, vs.t, vs.selected, vs.camera, None, vs.chain)

    def _on_ortho(self, e: Any, name: str, axes: tuple[int, int], flip_v: bool) -> None:
        vs = self.vs
        session = self._cur()
        P = session.positions(vs.t)
        uv = ortho_uv(P, axes, flip=(False, flip_v))
        value = e.image_x if axes[0] == 2 else e.image_y  # the depth axis of this view (model z)
        depth = ortho_coordinate(P, 2, value, flip=flip_v and axes[1] == 2)
        if e.type == "mousedown":
            j = nearest_handle(uv, e.image_x, e.image_y, 12)
            vs.ortho_drag = (name, j) if j is not None else None
            vs.selected = j if j is not None else vs.selected
            self._draw_overlay()
            self._draw_others()
        elif e.type == "mousemove" and vs.ortho_drag is not None and vs.ortho_drag[0] == name and e.buttons:
            t0 = time.perf_counter()  # the live preview in the frame (the side view redraws on release)
            self._draw_overlay(session.preview_depth(vs.t, vs.ortho_drag[1], depth, vs.camera, vs.chain))
            vs.last_drag_ms = (time.perf_counter() - t0) * 1e3
        elif e.type == "mouseup" and vs.ortho_drag is not None and vs.ortho_drag[0] == name:
            j = vs.ortho_drag[1]
            vs.ortho_drag = None
            self._do(session.drag_depth, vs.t, j, depth, vs.camera, None, vs.chain)

    async def _export(self) -> None:
        n = ui.notification("exporting: the reconstruction, TRC and BVH …", spinner=True, timeout=None)
        try:  # in the worker process: the page keeps answering while the BVH is fitted
            paths = await self.editor.exports().export(edited_reconstruction(self.ws), self.ws.folder / "exports")
        except Exception as exc:
            n.message, n.type, n.spinner, n.timeout = f"export failed: {exc}", "negative", False, 10
            return
        n.message, n.type, n.spinner, n.timeout = (f"exported {len(paths)} files to {self.ws.folder / 'exports'}",
                                                   "positive", False, 6)
        self.status.set_text("exported: " + ", ".join(Path(p).name for p in paths))

    def _apply_shape(self) -> None:
        vals = {k: float(s.value) for k, s in self.sliders.items()}
        self._do(self._cur().set_shape, Shape(**vals))

    def _rotate(self) -> None:
        deg = np.array([float(self.rot[a].value) for a in "xyz"])
        self._do(self._cur().rotate, self.vs.t, int(self.joint_sel.value), np.radians(deg))

    def _on_key(self, e: Any) -> None:
        if not e.action.keydown:
            return
        if e.key.space:
            self._toggle_play()
        elif e.key.arrow_left:
            self._goto(self.vs.t - 1)
        elif e.key.arrow_right:
            self._goto(self.vs.t + 1)
        elif e.key.name.lower() == "z" and (e.modifiers.ctrl or e.modifiers.meta):
            session = self._cur()
            self._do(session.redo if e.modifiers.shift else session.undo)

    def _toggle_play(self) -> None:
        vs = self.vs
        vs.playing = not vs.playing
        vs.play_from = (time.perf_counter(), vs.t)
        self.play.props(f"icon={'pause' if vs.playing else 'play_arrow'}")
        if not vs.playing:
            self._redraw_all()
            self._remember()

    def _tick(self) -> None:
        vs = self.vs
        if vs.playing:  # at the video's rate: the frame the clock says, frames skipped when drawing is slower
            t_wall, t_start = vs.play_from
            t = (t_start + int((time.perf_counter() - t_wall) * self.editor.ws.fps)) % self.n_frames
            if t != vs.t:
                self._goto(t)
        elif (vs.person, self._cur().version) != vs.drawn_version or reloaded(self._cur()):
            self._redraw_all()  # another tab (or, read-only, the editor holding the session) changed it
        elif vs.full_due is not None and time.perf_counter() >= vs.full_due:
            self._redraw_all()
            self._remember()

    def _set_mode(self, e: Any) -> None:
        vs = self.vs
        if e.value == "camera" and self.calibrated:
            self.mode_note.set_text("camera mode moves a monocular video's weak-perspective camera; this rig is "
                               "calibrated, its cameras are fixed — edit the pose (drag joints, in two views to "
                               "place them)")
            self.mode.value = vs.mode  # back to the mode it was in (this handler runs again: the note stays)
            return
        if e.value != vs.mode:
            self.mode_note.set_text("")
        vs.mode = e.value
        self._draw_overlay()

    def _set_tau(self, e: Any) -> None:
        self.vs.tau = int(e.value) if e.value is not None else 0
        self._remember()

    def _set_snap(self, e: Any) -> None:
        self.vs.auto_snap = bool(e.value)
        self._remember()

    def _set_second(self, c: Any = None, width: Any = None) -> None:
        if c is not None:
            self.vs.second = int(c)
        if width is not None:
            self.vs.second_width = int(width)
        self._draw_second()
        self._remember()
