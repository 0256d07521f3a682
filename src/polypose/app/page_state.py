"""An editor tab's view state (:class:`ViewState`) and the small pure helpers the page's parts share."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..body.model import JOINTS, PARENTS
from ..edit.camera_mode import drag_box, scale_box
from ..edit.pose import HANDLES
from ..edit.session import EditSession
from .render import (
    ViewWindow,
)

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


def restore_view_state(vs: ViewState, saved: dict[str, Any], n_frames: int, n_cams: int, keep_t: bool = False) -> None:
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


def reloaded(session: EditSession) -> bool:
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


def box_camera(session: Any, vs: ViewState, x: float, y: float) -> Any:
    """The camera-mode preview: the weak camera after dragging the box (or a corner) to (x, y)."""
    cam = session.track.weak_camera(vs.t)
    dx, dy = x - vs.drag_from[0], y - vs.drag_from[1]
    if vs.drag_box is None or vs.drag_box == "move":
        return drag_box(cam, dx, dy)
    try:
        return scale_box(cam, session.box(vs.t), vs.drag_box, dx, dy)
    except ValueError:
        return cam
