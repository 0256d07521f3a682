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

:class:`EditorPage` owns the tab's :class:`~.page_state.ViewState` and the widgets, in three parts: the layout
and the wiring here, the drawing (:mod:`.page_draw`) and the actions (:mod:`.page_actions`); every change of the
pose goes through the person's ``EditSession`` (``polypose.edit.session``); the numbers drawn come from
:class:`~polypose.app.server.Editor`.
Imported by the server when a page is first opened (NiceGUI is loaded then, not by every CLI command).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from nicegui import run, ui

from ..body.model import JOINTS
from ..edit.pose import HANDLES
from .page_actions import PageActions
from .page_state import SCENE_ACTIVE_FPS, SCENE_IDLE_FPS, ViewState, handle_legend, restore_view_state
from .segments3d import Segments
from .server import Editor


class EditorPage(PageActions):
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
        restore_view_state(vs, remembered.get("people", {}).get(str(vs.person), {}), self.n_frames,
                           len(editor.camera_names))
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
