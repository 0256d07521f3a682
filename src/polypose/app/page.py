"""The editor's page (iPose §4, Fig. 2): one browser tab's layout, its view state and the actions its events call.

Layout: a header naming the input, the person and the camera; the person list (every person of a reconstruction;
click one, or click them in the frame, to edit them) and, for a calibrated rig, the camera selector; the frame with
the edited body (point cloud, bones, coloured handles for the 15 movable joints, sized to the body) over the other
people dimmed — wheel to zoom about the cursor, drag the background to pan, "fit person" to crop around the person
and follow them (iPose's crop); below it the timeline with play (at the video's rate) / scrub and markers on edited
frames, and per view the disagreement of the pose with that view's detections. On the right the panel (mode camera /
shape / pose, undo / redo, auto-snap, propagation with τ, export), the other viewpoints (the rig's other cameras
with the pose reprojected, or side and top views to change depth for a single video), the 3D view, a large second
view of another camera (calibrated rigs; its width adjustable), shape sliders and the rotation widget. Keys: space
play, ←/→ frames, ctrl-z undo, ctrl-shift-z redo. Each tab's person, frame, camera, τ and auto-snap are kept in the
editing folder (``ui.json``); an edit in one tab is pushed to the others.

:class:`EditorPage` owns the tab's :class:`ViewState` and the widgets; every change of the pose goes through the
person's ``EditSession`` (``polypose.edit.session``); the numbers drawn come from :class:`~polypose.app.server.Editor`.
Imported by the server when a page is first opened (NiceGUI is loaded then, not by every CLI command).
"""

from __future__ import annotations

import base64
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from nicegui import run, ui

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
from .segments3d import Segments
from .server import THUMB_SCALE, Editor
from .sessions import edited_reconstruction

MAX_ZOOM = 4.0  # display px per image px at most
# the 3D view's render rate (three.js redraws the canvas this often whether anything changed or not; a browser
# without a GPU does it in software): low while the pointer is elsewhere, smooth while it turns the view
SCENE_IDLE_FPS, SCENE_ACTIVE_FPS = 2, 20
# the bones as (parent, child) index pairs: the body tree and the nose's bone to the head
BONES = np.array([(JOINTS.index("head") if j == 24 else int(PARENTS[j]), j) for j in range(1, 25)])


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


class EditorPage:
    """One browser tab of the editor: its layout, its view state and the actions its events call."""

    def __init__(self, editor: Editor) -> None:
        self.editor = editor
        self.shown_width = -1  # the main view's width in the browser

    async def build(self) -> None:
        """Lay the page out, restore what the tab showed last, wire the events."""
        await self._restore_state()
        self.edits: list[Any] = []  # the controls that change the session (disabled when read-only)
        self.header = ui.label().classes("text-base font-medium").props("id=header")
        with ui.dialog().props("persistent") as self.busy, ui.card().classes("items-center"):
            ui.spinner(size="lg")
            self.busy_text = ui.label().props("id=busy")
        ui.label(self.ws.description).classes("text-sm text-gray-600")
        with ui.row().classes("w-full no-wrap items-start"):
            with ui.column():
                self._build_main_view()
            with ui.column().classes("gap-2"):
                self._build_tools()
                self._build_scene()
                self._build_second_view()
                self._build_panels()
        self.views: dict[Any, Any] = {}  # the other cameras' thumbnails (camera → (column, image)) or the depth views
        self._wire_events()

    async def _restore_state(self) -> None:
        """The view state of this tab: the person and frame it showed last (the person's session opened)."""
        editor = self.editor
        self.ws = ws = editor.ws
        self.vs = vs = ViewState()
        self.n_frames = editor.n_frames
        self.calibrated = editor.rig is not None
        remembered = ws.ui_state()
        last = remembered.get("person")
        if last is not None and int(last) in ws.people and ws.has_session(int(last)):
            vs.person = int(last)
        else:
            vs.person = ws.current
        _restore(vs, remembered.get("people", {}).get(str(vs.person), {}), self.n_frames, len(editor.camera_names))
        if not ws.is_open(vs.person):
            await run.io_bound(ws.person, vs.person)

    def _build_main_view(self) -> None:
        """The people, the camera, the zoom, the frame with its handles, the timeline and the status lines."""
        editor, vs = self.editor, self.vs
        with ui.row().classes("items-center gap-2"):
            self.people_row = ui.row().classes("gap-1 items-center").props("id=people")
            self.people_drawn: int | None = None  # the person the list was drawn for
            if self.calibrated:
                self.cam_sel = ui.select({c: n for c, n in enumerate(editor.camera_names)}, value=vs.camera,
                                    label="camera").props("dense id=camera-select").classes("w-32")
            self.fit_btn = ui.button("fit person").props("dense flat id=fit-person").tooltip(
                "zoom on the person and follow them from frame to frame (wheel: zoom, drag the background: "
                "pan)")
            ui.button("whole frame").props("dense flat id=zoom-reset").on_click(lambda: self._reset_zoom())
        self.image = ui.interactive_image(self._frame_url(vs.camera, vs.t),
                                          events=["mousedown", "mousemove", "mouseup"],
                                     cross=False, sanitize=False)
        # sanitize=False: the overlay is generated here from numbers and fixed names only (no user text);
        # DOMPurify on every drag update would cost the round trip
        self.image.props("id=frame-view")
        with ui.row().classes("items-center w-full"):
            self.play = ui.button(icon="play_arrow").props("id=play dense")
            self.slider = ui.slider(min=0, max=self.n_frames - 1, value=vs.t).props("label-always").classes(
                "w-96")
            self.frame_label = ui.label().props("id=frame-label")
        self.markers = ui.row().classes("gap-1")
        self.status = ui.label().classes("text-xs text-gray-500").props("id=status").style(
            "max-width: 600px; overflow-wrap: anywhere")
        self.disagreement = ui.label().classes("text-sm").props("id=view-disagreement")
        ui.html(handle_legend(), sanitize=False).classes("text-xs text-gray-600").props("id=legend")
        self.notice = ui.label().classes("text-xs text-gray-700").props("id=propagation-notice").style(
            "max-width: 600px")

    def _build_tools(self) -> None:
        """The mode, undo and redo, the joint tools, auto-snap, τ, propagate and export."""
        vs = self.vs
        with ui.row().classes("items-center"):
            self.mode = ui.toggle(["camera", "shape", "pose"], value="pose").props("id=mode")
            self._edit_button("undo", lambda: self._do(self._cur().undo))
            self._edit_button("redo", lambda: self._do(self._cur().redo))
        self.mode_note = ui.label().classes("text-xs text-orange-800").props("id=mode-note").style(
            "max-width: 420px")
        with ui.row().classes("items-center"):
            self.chain_box = ui.checkbox("limb follows", value=False).props("id=chain").tooltip(
                "a dragged joint carries the joints below it (off: the paper's ring / two-bone constraints "
                "keep them)")
            self._edit_button("flip", self._flip)
            self.edits[-1].tooltip(
                "the selected joint to the other side of its ring or sphere: same image position, the other "
                "depth")
        with ui.row().classes("items-center"):
            self.snap_box = ui.checkbox("auto-snap", value=vs.auto_snap).props("id=auto-snap").tooltip(
                "after a drag, fit the limb to the person's mask in this frame")
            self.snap_box.set_visibility(not self.calibrated)  # a calibrated rig has no person masks to snap to
            self.tau_in = ui.number("τ frames", value=vs.tau, min=0, max=60, step=1, precision=0).props(
                "dense id=tau").classes("w-24")
            self._edit_button("propagate", self._propagate)
            self._edit_button("export", self._export)

    def _build_scene(self) -> None:
        """The other people's buttons and the 3D view."""
        self.others = ui.row().classes("gap-1")
        self.scene = ui.scene(width=380, height=300, grid=(4, 8), fps=SCENE_IDLE_FPS).props("id=scene3d")
        self.scene.on("mouseenter", lambda: self._scene_rate(SCENE_ACTIVE_FPS))
        self.scene.on("mouseleave", lambda: self._scene_rate(SCENE_IDLE_FPS))
        self.scene.move_camera(x=0.6, y=-2.2, z=1.4, look_at_x=0.0, look_at_y=0.0, look_at_z=0.85)
        with self.scene:  # made once, updated in place (a rebuild per frame step was its largest cost)
            self.bones_others = Segments().material("#90a4ae")
            self.bones = Segments().material("#26a69a")
            self.joints3d = {j: self.scene.sphere(0.035).material("#ffca28") for j in HANDLES}

    def _build_second_view(self) -> None:
        """A calibrated rig's large second view and its camera and width controls."""
        editor, vs = self.editor, self.vs
        if self.calibrated and len(editor.camera_names) > 1:
            with ui.row().classes("items-center gap-2"):
                self.second_sel = ui.select({c: n for c, n in enumerate(editor.camera_names)}, value=vs.second,
                                       label="second view").props("dense id=second-camera").classes("w-32")
                self.second_w = ui.slider(min=240, max=960, step=20, value=vs.second_width).props(
                    "id=second-width").classes("w-40").tooltip("the second view's width")
            self.second = ui.interactive_image(self._frame_url(vs.second, vs.t, thumb=True),
                                               sanitize=False).props(
                "id=second-view")

    def _build_panels(self) -> None:
        """The shape sliders and the 3D rotation widget."""
        with ui.expansion("shape", value=False).classes("w-96"):
            self.sliders: dict[str, Any] = {}
            for name, lo, hi in (("height_m", 1.2, 2.2), ("leg_scale", 0.7, 1.3), ("arm_scale", 0.7, 1.3),
                                 ("torso_scale", 0.7, 1.3), ("shoulder_width_m", 0.2, 0.55),
                                 ("hip_width_m", 0.1, 0.4)):
                ui.label(name).classes("text-xs")
                self.sliders[name] = ui.slider(min=lo, max=hi, step=0.005,
                                          value=float(getattr(self._cur().track.shape, name) or 0)
                                          ).props("label")
            self._edit_button("apply shape", self._apply_shape, "apply-shape")
        with ui.expansion("rotate joint (3D widget)", value=False).classes("w-96"):
            self.joint_sel = ui.select({j: JOINTS[j] for j in range(24)}, value=JOINTS.index("left_elbow"))
            self.rot = {a: ui.slider(min=-45, max=45, step=1, value=0).props("label") for a in "xyz"}
            self._edit_button("rotate", self._rotate)

    def _wire_events(self) -> None:
        """Each control's event to its action; the keyboard, the play timer; the first drawing."""
        editor, ws, vs = self.editor, self.ws, self.vs
        if ws.read_only:
            for b in self.edits:
                b.disable()
        self.image.on_mouse(self._on_mouse)
        self.image.on("wheel.prevent", self._on_wheel, ["offsetX", "offsetY", "deltaY"])
        self.fit_btn.on_click(self._fit_person)
        self.slider.on_value_change(lambda e: self._goto(int(e.value)) if int(e.value) != vs.t else None)
        self.mode.on_value_change(self._set_mode)
        self.chain_box.on_value_change(lambda e: setattr(vs, "chain", bool(e.value)))
        self.snap_box.on_value_change(self._set_snap)
        self.tau_in.on_value_change(self._set_tau)
        if self.calibrated:
            self.cam_sel.on_value_change(
                lambda e: self._switch_camera(int(e.value)) if int(e.value) != vs.camera else None)
            if len(editor.camera_names) > 1:
                self.second_sel.on_value_change(lambda e: self._set_second(c=e.value))
                self.second_w.on_value_change(lambda e: self._set_second(width=e.value))
        self.play.on_click(self._toggle_play)
        ui.keyboard(on_key=self._on_key)
        ui.timer(0.04, self._tick)
        self._redraw_all()

    def _edit_button(self, text: str, action: Callable[..., Any], element_id: str | None = None) -> Any:
        """A button that changes the session (disabled when read-only)."""
        button = ui.button(text, on_click=action).props(f"id={element_id or text} dense")
        self.edits.append(button)
        return button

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
        _restore(vs, saved, self.n_frames, len(self.editor.camera_names), keep_t=True)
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
                self._draw_overlay(weak_preview=_box_camera(session, vs, x, y))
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
        elif (vs.person, self._cur().version) != vs.drawn_version or _reloaded(self._cur()):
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


def handle_legend() -> str:
    """What the handle colours mean, from the joint classes themselves (HTML)."""
    from ..edit.pose import JOINT_CLASS
    from .render import CLASS_COLOURS

    parts = []
    for cls, colour in CLASS_COLOURS.items():
        names = dict.fromkeys(JOINTS[j].removeprefix("left_").removeprefix("right_").replace("spine3", "chest")
                              for j in HANDLES
                              if JOINT_CLASS[j] == cls)
        parts.append(f'<b style="color:{colour}">●</b> {", ".join(names)}')
    return ("handles: " + " · ".join(parts) + "; light blue dots: the body's surface; grey lines: the other "
            "people")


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
