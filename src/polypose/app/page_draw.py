"""What an editor tab draws: the frame with its overlay, the 3D view, the people, the other views, the timeline.

:class:`PageDrawing` holds the widgets (made by :class:`~.page.EditorPage`) and redraws them from the view state
and the person's ``EditSession``; the actions (:class:`~.page_actions.PageActions`) call it.
"""

from __future__ import annotations

import base64
import time
from typing import Any

import numpy as np
from nicegui import ui

from ..body.surface import sample_surface
from ..edit.pose import Pose
from ..edit.session import EditSession
from ..edit.views import WeakView
from .page_state import BONES, MAX_ZOOM, ViewState
from .render import (
    ViewWindow,
    ortho_view_svg,
    overlay_svg,
)
from .server import THUMB_SCALE, Editor
from .sessions import EditWorkspace


class PageDrawing:
    """The widgets of one tab and how they are drawn.

    The attributes are made by ``EditorPage.build`` (the widgets are NiceGUI elements).
    """

    bones: Any
    bones_others: Any
    busy: Any
    busy_text: Any
    calibrated: bool
    cam_sel: Any
    chain_box: Any
    disagreement: Any
    editor: Editor
    edits: list[Any]
    fit_btn: Any
    frame_label: Any
    header: Any
    image: Any
    joint_sel: Any
    joints3d: Any
    markers: Any
    mode: Any
    mode_note: Any
    n_frames: int
    notice: Any
    others: Any
    people_drawn: int | None
    people_row: Any
    play: Any
    rot: Any
    scene: Any
    second: Any
    second_sel: Any
    second_w: Any
    shown_width: int
    slider: Any
    sliders: dict[str, Any]
    snap_box: Any
    status: Any
    tau_in: Any
    views: dict[Any, Any]
    vs: ViewState
    ws: EditWorkspace

    def _goto(self, t: int) -> None:
        """An action (:class:`~.page_actions.PageActions`); the drawings wire it to their widgets."""
        raise NotImplementedError

    def _switch_camera(self, c: int) -> None:
        """An action (:class:`~.page_actions.PageActions`); the drawings wire it to their widgets."""
        raise NotImplementedError

    async def _switch_person(self, q: int) -> None:
        """An action (:class:`~.page_actions.PageActions`); the drawings wire it to their widgets."""
        raise NotImplementedError

    def _on_ortho(self, e: Any, name: str, axes: tuple[int, int], flip_v: bool) -> None:
        """An action (:class:`~.page_actions.PageActions`); the drawings wire it to their widgets."""
        raise NotImplementedError

    def _cur(self) -> EditSession:
        return self.editor.session(self.vs.person)

    def _window(self) -> ViewWindow:
        return self.vs.window or self.editor.whole(self.vs.camera)

    def _title(self) -> str:
        cam = f" — camera {self.editor.camera_names[self.vs.camera]}" if self.calibrated else ""
        ro = " (read-only)" if self.ws.read_only else ""
        return f"polypose edit — {self.ws.target.name} — person {self.vs.person}{cam}{ro}"

    def _frame_url(self, camera: int, t: int, thumb: bool = False) -> str:
        if thumb:
            return f"/polypose/frame/{camera}/{t}.jpg?thumb=1"
        w = self._window()
        return (f"/polypose/frame/{camera}/{t}.jpg?x0={w.x0:.2f}&y0={w.y0:.2f}&s={w.scale:.5f}&w={w.width}"
                f"&h={w.height}")

    def _follow_window(self) -> None:
        vs = self.vs
        editor = self.editor
        if not vs.follow:
            return
        p2, _ = editor.points_px(vs.person, vs.t, vs.camera)
        ok = np.isfinite(p2).all(-1)
        if ok.sum() < 3:
            return
        box = np.array([*p2[ok].min(0), *p2[ok].max(0)])
        fit = editor.whole(vs.camera)
        vs.window = self._window().around(box, editor.camera_size(vs.camera), fit.scale, MAX_ZOOM)

    def _draw_overlay(self, pose: Pose | None = None, weak_preview: Any = None) -> None:
        vs = self.vs
        session = self._cur()
        track = session.track
        if weak_preview is not None:
            P = track.pose(vs.t).fk(track.model)[0]
            cloud, _ = sample_surface(P, track.shape.height_m, 24)
            view = WeakView(weak_preview)
            p2, c2 = view.project(P), view.project(cloud)
        else:
            p2, c2 = self.editor.points_px(vs.person, vs.t, vs.camera, pose)
        box = None
        if vs.mode == "camera" and track.weak is not None:
            box = np.array([*np.nanmin(p2, 0), *np.nanmax(p2, 0)])
        w = self._window()
        self.image.set_content(overlay_svg(p2, c2, w.scale, vs.selected, box, handles=vs.mode == "pose",
                                      offset=(w.x0, w.y0), others=self.editor.others_px(vs.t, vs.camera, vs.person)))

    def _scene_rate(self, fps: int) -> None:
        self.scene.props["fps"] = fps

    def _draw_3d(self) -> None:
        vs = self.vs
        track = self._cur().track
        P = self._cur().positions(vs.t)
        origin = P[0].copy()
        up = track.rig is None  # camera-aligned model frame → z up for the viewer

        def shown(X: np.ndarray) -> np.ndarray:
            Q = X - origin
            return np.stack([Q[:, 0], Q[:, 2], -Q[:, 1]], axis=-1) if up else Q

        Q = shown(P)
        floor = np.array([0.0, 0.0, np.nanmin(Q[:, 2])])  # feet on the grid
        Q -= floor
        others = [shown(R) - floor for _q, R in self.editor.others(vs.t, vs.person)]
        self.bones.set_segments(Q[BONES])
        self.bones_others.set_segments(np.concatenate([R[BONES] for R in others]) if others else None)
        for j, ball in self.joints3d.items():
            ball.visible(bool(np.isfinite(Q[j]).all()))
            if np.isfinite(Q[j]).all():
                ball.move(*(round(float(v), 4) for v in Q[j]))
            ball.material("#ff7043" if j == vs.selected else "#ffca28")

    def _draw_people(self) -> None:
        if self.people_drawn == self.vs.person:  # the list changes with the person edited only
            return
        self.people_drawn = self.vs.person
        self.people_row.clear()
        with self.people_row:
            ui.label("people:").classes("text-sm")
            for q in sorted(self.ws.people):
                b = ui.button(f"#{q} · {self.ws.people[q]} frames",
                              on_click=lambda _e, q=q: self._switch_person(q)).props(
                    f"dense no-caps id=person-{q}" + ("" if q == self.vs.person else " flat"))
                b.tooltip("the person edited" if q == self.vs.person
                          else f"edit person {q} (or click them in the frame)")

    def _draw_second(self) -> None:
        vs = self.vs
        editor = self.editor
        if not (self.calibrated and len(editor.camera_names) > 1):
            return
        c = vs.second if vs.second != vs.camera else (vs.camera + 1) % len(editor.camera_names)
        if self.second_sel.value != c:
            self.second_sel.value = c
        s = vs.second_width / editor.camera_size(c)[0]
        p2, _ = editor.points_px(vs.person, vs.t, c)
        self.second.set_source(f"/polypose/frame/{c}/{vs.t}.jpg?view=second&x0=0&y0=0&s={s:.5f}"
                               f"&w={vs.second_width}&h={round(editor.camera_size(c)[1] * s)}")
        self.second.set_content(overlay_svg(p2, None, s, handles=False, others=editor.others_px(vs.t, c, vs.person),
                                       ids=False))
        self.second.style(f"width: {vs.second_width}px")

    def _draw_others(self) -> None:
        """Update the other viewpoints in place (made once: a click on one is never lost to a rebuild)."""
        vs = self.vs
        editor = self.editor
        if self.calibrated and len(editor.camera_names) > 1:
            if not self.views:
                with self.others:
                    for c, name in enumerate(editor.camera_names):
                        s = THUMB_SCALE * editor.scale(c)
                        with ui.column().classes("gap-0 items-center") as col:
                            img = ui.interactive_image(self._frame_url(c, vs.t, thumb=True), events=["click"],
                                                       sanitize=False).style(
                                f"width: {editor.camera_size(c)[0] * s:.0f}px")
                            img.on_mouse(lambda _e, c=c: self._switch_camera(c))
                            img.tooltip(f"{name} (click to edit in this view)")
                            ui.label(name).classes("text-xs").props(f"id=thumb-{name}")
                        self.views[c] = (col, img)
            for c, (col, img) in self.views.items():
                col.set_visibility(c != vs.camera)
                if c != vs.camera:
                    p2, _ = editor.points_px(vs.person, vs.t, c)
                    img.set_source(self._frame_url(c, vs.t, thumb=True))
                    img.set_content(overlay_svg(p2, None, THUMB_SCALE * editor.scale(c), handles=False,
                                                others=editor.others_px(vs.t, c, vs.person), ids=False))
            return
        if not self.views:  # drag a handle here to move it along the depth axis (its image position kept)
            with self.others:
                for name, axes, flip_v in (("side", (2, 1), False), ("top", (0, 2), True)):
                    img = ui.interactive_image(events=["mousedown", "mousemove", "mouseup"], cross=False)
                    img.props(f"id={name}-view").style("width: 220px").tooltip(
                        "drag a joint here to move it in depth: a wrist, ankle or neck keeps its image position "
                        "(the elbow or knee bends); a joint on a single bone can only take the depths where its "
                        "pixel's ray meets the bone, and moves in the image as the bone requires (flip: the other "
                        "depth, same pixel)")
                    img.on_mouse(lambda e, name=name, axes=axes, flip_v=flip_v: self._on_ortho(e, name, axes, flip_v))
                    self.views[name] = img
        P = self._cur().positions(vs.t)
        for name, axes, flip_v, title_ in (("side", (2, 1), False, "side: drag = depth (→ far)"),
                                           ("top", (0, 2), True, "top: drag = depth (↑ far)")):
            svg = ortho_view_svg(P, axes, flip=(False, flip_v), title=title_, selected=vs.selected)
            self.views[name].set_source("data:image/svg+xml;base64," + base64.b64encode(svg.encode()).decode())

    def _draw_timeline(self) -> None:
        vs = self.vs
        session = self._cur()
        self.frame_label.set_text(f"frame {int(session.track.frames[vs.t])} ({vs.t + 1}/{self.n_frames})")
        edited = tuple(session.edited_frames())
        if edited != vs.markers:
            vs.markers = edited
            self.markers.clear()
            with self.markers:
                for f in edited:
                    ui.button(str(f), on_click=lambda _e, f=f: self._goto(f)).props("dense flat size=sm color=orange")
        self.status.set_text(("read-only: another editor holds this session; " if self.ws.read_only else "")
                        + f"{len(edited)} frames edited, every edit saved (version {session.version}); last drag "
                        f"preview {vs.last_drag_ms:.1f} ms")

    def _draw_disagreement(self) -> None:
        d = self.editor.disagreement_px(self.vs.person, self.vs.t)
        if d:
            self.disagreement.set_text("disagreement with each view's detections (mean px over the joints): "
                                       + ", ".join(
                f"{n} {'—' if v is None else f'{v:.1f}'}" for n, v in d.items()))
        elif self.calibrated:
            self.disagreement.set_text("no cached detections for this session: run `polypose detect` on it to see the "
                                  "disagreement per view")

    def _redraw_all(self, light: bool = False) -> None:
        """Draw everything.

        ``light``: the frame, its overlay and the timeline only (a frame step, play, zoom); the rest follows when
        the stepping pauses.
        """
        vs = self.vs
        self._follow_window()
        w = self._window()
        if w.width != self.shown_width:  # only what changed goes to the browser
            self.shown_width = w.width
            self.image.style(f"width: {w.width}px")
        self.image.set_source(self._frame_url(vs.camera, vs.t))
        title = self._title()
        if title != self.header.text:
            self.header.set_text(title)
            ui.page_title(title)
        self._draw_overlay()
        self._draw_timeline()
        if light:
            vs.full_due = time.perf_counter() + 0.15
        else:
            vs.full_due = None
            self._draw_second()
            self._draw_disagreement()
            self._draw_3d()
            self._draw_others()
            self._draw_people()
        vs.drawn_version = (vs.person, self._cur().version)
