"""The editor's drawing helpers and request guard, without a browser."""

from __future__ import annotations

import asyncio
import re

import numpy as np
import pytest

from polypose.app.render import box_corner, nearest_handle, ortho_view_svg, overlay_svg
from polypose.app.server import GuardMiddleware
from polypose.body.model import JOINTS
from polypose.edit.pose import HANDLES


def test_overlay_has_one_handle_per_movable_joint_at_its_projection(rng):
    P = rng.uniform(0, 500, (25, 2))
    svg = overlay_svg(P, rng.uniform(0, 500, (100, 2)), 0.5, selected=HANDLES[0], box_px=np.array([1, 2, 300, 400]))
    ids = re.findall(r'id="h-([a-z_0-9]+)" cx="([0-9.]+)" cy="([0-9.]+)"', svg)
    assert [i for i, _, _ in ids] == [JOINTS[j] for j in HANDLES]
    for (name, cx, cy), j in zip(ids, HANDLES, strict=True):
        assert abs(float(cx) - P[j, 0] * 0.5) < 0.06 and abs(float(cy) - P[j, 1] * 0.5) < 0.06, name
    assert 'id="camera-box"' in svg and svg.count("<line") == 24
    assert "h-" not in overlay_svg(P, None, 1.0, handles=False)
    assert ortho_view_svg(np.c_[P, P[:, :1]] / 500, (0, 1)).startswith("<svg")


def test_picking_a_handle_and_a_box_corner():
    P = np.full((25, 2), np.nan)
    P[JOINTS.index("left_wrist")] = (100, 100)
    P[JOINTS.index("left_elbow")] = (130, 100)
    assert nearest_handle(P, 104, 98, 10) == JOINTS.index("left_wrist")
    assert nearest_handle(P, 200, 200, 10) is None
    assert box_corner(np.array([10, 20, 110, 220]), 108, 222, 5) == "br"
    assert box_corner(np.array([10, 20, 110, 220]), 60, 120, 5) is None


def _call(mw: GuardMiddleware, path: str, query: str = "", headers: dict | None = None) -> tuple[int, list]:
    sent: list = []
    reached = []

    async def app(scope, receive, send):
        reached.append(scope["path"])
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

    mw.app = app

    async def send(message):
        sent.append(message)

    async def receive():
        return {"type": "http.request", "body": b""}

    scope = {"type": "http", "path": path, "query_string": query.encode(),
             "headers": [(k.encode(), v.encode()) for k, v in (headers or {}).items()]}
    asyncio.run(mw(scope, receive, send))
    return sent[0]["status"], sent[0].get("headers", [])


def test_guard_needs_the_token_and_limits_bodies():
    mw = GuardMiddleware(None, token="s3cret")  # type: ignore[arg-type]
    assert _call(mw, "/")[0] == 401
    assert _call(mw, "/", "token=wrong")[0] == 401
    status, headers = _call(mw, "/", "token=s3cret")
    assert status == 200 and any(k == b"set-cookie" and b"polypose_token=s3cret" in v for k, v in headers)
    assert _call(mw, "/polypose/api/state", headers={"cookie": "polypose_token=s3cret"})[0] == 200
    assert _call(mw, "/", "token=s3cret", headers={"content-length": str(2 << 20)})[0] == 413
    open_mw = GuardMiddleware(None, token=None)  # type: ignore[arg-type]
    assert _call(open_mw, "/")[0] == 200


def test_the_editors_frame_reader_gives_the_videos_frames(pose2sim_demo):
    """The reader kept open between requests (forward steps, jumps back and far ahead) returns exactly the frames
    a fresh decode of each frame number does."""
    from polypose.app.frames import FrameReader
    from polypose.io.video import open_source

    source = open_source(pose2sim_demo / "videos" / "cam02.mp4")
    reader = FrameReader(source)
    order = [0, 1, 2, 5, 4, 40, 41, 90, 3, 60]  # steps, a step back, jumps beyond max_forward, back to the start
    for f in order:
        want = next(img for _, img in source.frames([f]))
        got = reader.rgb(f)
        assert got is not None and np.array_equal(got, want), f
    assert reader.rgb(10_000) is None  # past the end: None, and the reader recovers
    assert np.array_equal(reader.rgb(7), next(img for _, img in source.frames([7])))


def test_view_window_zooms_about_the_cursor_and_stays_in_the_image():
    from polypose.app.render import ViewWindow

    size = (1088, 1920)
    w = ViewWindow.whole(size, 0.45)
    z = w.zoomed(200.0, 300.0, 1.25, size, 0.45, 4.0)
    assert z.to_image(200.0, 300.0) == pytest.approx(w.to_image(200.0, 300.0))  # the point under the cursor
    assert z.scale == pytest.approx(0.5625) and (z.width, z.height) == (w.width, w.height)
    far = z.panned(-1e5, -1e5, size)  # dragged far: clamped to the image's far corner
    assert far.x0 + far.width / far.scale == pytest.approx(size[0]) and far.y0 + far.height / far.scale == \
        pytest.approx(size[1])
    out = w.zoomed(10, 10, 0.5, size, 0.45, 4.0)  # never smaller than the whole frame (centred on it)
    assert out.scale == w.scale and abs(out.x0) < 1 and abs(out.y0) < 1
    box = np.array([400.0, 600.0, 600.0, 1200.0])
    a = w.around(box, size, 0.45, 4.0)
    x0, y0 = a.to_image(0, 0)
    x1, y1 = a.to_image(a.width, a.height)
    assert x0 <= 400 and y0 <= 600 and x1 >= 600 and y1 >= 1200 and a.scale > w.scale  # the box, larger
