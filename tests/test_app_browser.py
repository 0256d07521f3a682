"""The browser editor in a real browser: Debian's chromium driven by Playwright, the server a real `polypose edit`.

Open a session, drag a joint handle with the mouse, check the 3D pose changed and the bone lengths did not, undo,
redo, reload the page, restart the server, check the edit is still there, export and read the files back.
Screenshots land in the test's temporary folder (the path is printed with ``pytest -s``).
"""

from __future__ import annotations

import http.client
import json
import signal
import statistics
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from editor_driver import CHROMIUM, Server, drag, edit, free_port, handle_centre, open_editor, snap_off, state, wait

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")


@pytest.fixture(scope="module")
def video(pose2sim_demo, blazepose_models) -> Path:
    return pose2sim_demo / "videos" / "cam01.mp4"


def test_edit_in_the_browser_survives_reload_and_restart(video, tmp_path, browser):
    port = free_port()
    server = Server(video, tmp_path / "edit", port)
    server.start()
    shots = tmp_path / "screenshots"
    shots.mkdir()
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.goto(server.url())
        page.wait_for_selector("#h-left_wrist", timeout=30000)
        page.screenshot(path=str(shots / "1_opened.png"))
        assert page.locator("#auto-snap").get_attribute("aria-checked") == "true"  # on by default
        snap_off(page)  # the edit below is the drag alone (snapping: engine tests)
        before = server.state(0)
        trips = drag(page, "left_wrist", 45, -35)
        wait(lambda: server.state(0)["version"] > before["version"], what="the drag to be recorded")
        after = server.state(0)
        page.screenshot(path=str(shots / "2_dragged.png"))
        P0, P1 = np.array(before["positions_m"]), np.array(after["positions_m"])
        wrist = after["joints"].index("left_wrist")
        assert np.linalg.norm(P1[wrist] - P0[wrist]) > 0.02  # the 3D pose changed
        np.testing.assert_allclose(after["bone_lengths_m"], before["bone_lengths_m"], atol=1e-9)  # bones did not
        moved_px = np.array(after["handles_px"])[after["handles"].index("left_wrist")]
        assert np.linalg.norm(moved_px - np.array(before["handles_px"])[before["handles"].index("left_wrist")]) > 30
        assert len(trips) >= 6  # every move came back redrawn (the latency itself is reported, not asserted)
        print(f"\nscreenshots: {shots}; drag round trips (ms): median {statistics.median(trips):.0f}, "
              f"max {max(trips):.0f} over {len(trips)} moves")

        page.keyboard.press("Control+z")  # undo
        wait(lambda: server.state(0)["version"] > after["version"], what="undo")
        np.testing.assert_allclose(server.state(0)["positions_m"], before["positions_m"], atol=1e-9)
        page.locator("#redo").click()
        wait(lambda: np.allclose(server.state(0)["positions_m"], after["positions_m"], atol=1e-9), what="redo")

        page.reload()  # a browser reload: the edit is still drawn where it was left, auto-snap still off
        page.wait_for_selector("#h-left_wrist", timeout=30000)
        assert page.locator("#auto-snap").get_attribute("aria-checked") == "false"
        x, y = handle_centre(page, "left_wrist")
        img = page.locator("#frame-view img").first.bounding_box()
        assert img is not None
        scale = img["height"] / 1920
        assert abs((x - img["x"]) / scale - moved_px[0]) < 3 and abs((y - img["y"]) / scale - moved_px[1]) < 3

        server.stop(signal.SIGKILL)  # a crash, not a clean stop: the log has every acknowledged edit
        server.start()
        page.goto(server.url())
        page.wait_for_selector("#h-left_wrist", timeout=30000)
        np.testing.assert_allclose(server.state(0)["positions_m"], after["positions_m"], atol=1e-9)
        page.screenshot(path=str(shots / "3_after_restart.png"))

        page.locator("#export").click()
        exports = tmp_path / "edit" / "exports"
        wait(lambda: (exports / "reconstruction.json").is_file() and any(exports.glob("*.trc")), what="export")
        from polypose.body.fit import skeleton_from_body
        from polypose.io.reconstruction import read_reconstruction
        from polypose.skeleton import SHELF14

        recon = read_reconstruction(exports / "reconstruction.json")
        want = skeleton_from_body(np.array(after["positions_m"])[None], SHELF14)[0]
        np.testing.assert_allclose(recon.points_3d[0, 0], want, atol=1e-6)
        from polypose.reconstruction import JointStatus

        assert (recon.status == JointStatus.ESTIMATED).all()  # a monocular body: estimated, not triangulated
        assert recon.provenance["edited_frames"] == {"0": [int(after["frame"])]}
        trc = next(exports.glob("*.trc")).read_text().splitlines()
        assert trc[0].startswith("PathFileType") and "left_wrist" in trc[3]

        # camera mode: dragging the box moves the projection by the drag (Eq. 1)
        page.get_by_text("camera", exact=True).click()
        page.wait_for_selector("#camera-box", timeout=10000)
        box = page.locator("#camera-box").bounding_box()
        assert box is not None
        w0 = server.state(0)["weak"]
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.move(cx + 20, cy + 10, steps=4)
        page.mouse.up()
        wait(lambda: server.state(0)["weak"] != w0, what="the camera-mode drag")
        w1 = server.state(0)["weak"]
        scale = img["height"] / 1920
        dx_px = 20 / scale
        assert (w1[0] - w0[0]) == pytest.approx(2 / 1080 * dx_px / w0[2], rel=0.05)
        page.screenshot(path=str(shots / "4_camera_mode.png"))
    finally:
        server.stop()


def test_bad_input_gives_one_clear_line(tmp_path):
    bad = tmp_path / "notes.txt"
    bad.write_text("not a video")
    out = subprocess.run([sys.executable, "-m", "polypose.cli", "edit", str(bad)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2
    assert "notes.txt" in out.stderr + out.stdout and "Traceback" not in out.stderr + out.stdout


def test_other_interfaces_need_the_token(video, tmp_path):
    port = free_port()
    server = Server(video, tmp_path / "edit", port, host="0.0.0.0")
    server.start()
    try:
        line = next(ln for ln in server.output.splitlines() if "token=" in ln)
        token = line.split("token=")[1].strip()
        for path in ("/", "/polypose/api/state?t=0", "/polypose/frame/0/0.jpg"):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(server.url(path), timeout=10)
            assert err.value.code == 401
            with pytest.raises(urllib.error.HTTPError):
                urllib.request.urlopen(server.url(path + ("&" if "?" in path else "?") + "token=wrong"), timeout=10)
        with urllib.request.urlopen(server.url(f"/?token={token}"), timeout=10) as r:
            assert r.status == 200
            cookie = r.headers["set-cookie"].split(";")[0]
        req = urllib.request.Request(server.url("/polypose/api/state?t=0"), headers={"Cookie": cookie})
        with urllib.request.urlopen(req, timeout=10) as r:
            assert json.loads(r.read())["n_frames"] == 100
        # nothing of the disk is served: paths out of the frame route are not found
        for path in ("/polypose/frame/0/..%2F..%2Fedit.sqlite", "/polypose/frame/9/0.jpg", "/polypose/frame/0/999.jpg",
                     "/edit.sqlite", "/../edit.sqlite"):
            req = urllib.request.Request(server.url(path), headers={"Cookie": cookie})
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(req, timeout=10)
            assert err.value.code in (404, 422), path
        # NiceGUI's own static routes do not reach out of their folders either (../, encoded, absolute)
        secret = (tmp_path / "secret.txt")
        secret.write_text("polypose-secret-4711")
        for path in ("/_nicegui/static/..%2F..%2F..%2F..%2Fetc%2Fpasswd", "/_nicegui/static/../../../../etc/passwd",
                     f"/_nicegui/static/{secret}", f"/_nicegui/static/..%2F{'..%2F' * 12}{str(secret)[1:]}",
                     f"/_nicegui/components/{secret}", "/_nicegui/static/%2e%2e/%2e%2e/%2e%2e/etc/passwd"):
            req = urllib.request.Request(server.url(path), headers={"Cookie": cookie})
            try:
                with urllib.request.urlopen(req, timeout=10) as r:
                    body = r.read().decode(errors="replace")
            except urllib.error.HTTPError as e:
                assert e.code in (400, 404, 405), path
                continue
            assert "polypose-secret-4711" not in body and "root:x:" not in body, path
        # a body over 1 MiB is refused from its Content-Length, before it is read: the answer comes with the
        # headers alone (sending the 2 MiB too races the server closing the connection: a broken pipe)
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
        conn.putrequest("POST", "/polypose/api/state")
        conn.putheader("Cookie", cookie)
        conn.putheader("Content-Length", str(2 << 20))
        conn.endheaders()
        assert conn.getresponse().status == 413
        conn.close()
    finally:
        server.stop()


def test_multi_view_session_shows_every_camera(pose2sim_demo, blazepose_models, tmp_path, browser):
    port = free_port()
    server = Server(pose2sim_demo, tmp_path / "edit", port)
    server.start()
    try:
        page = browser.new_page(viewport={"width": 1500, "height": 1000})
        page.goto(server.url())
        page.wait_for_selector("#h-left_wrist", timeout=30000)
        thumbs = page.locator("img[src*='thumb=1']:visible")
        wait(lambda: thumbs.count() == 3, what="the three other cameras")
        assert not page.locator("#auto-snap").is_visible()  # no person masks to snap to in a calibrated rig
        before = {c: server.state(0) if c == 0 else state(server, 0, c) for c in range(4)}
        drag(page, "right_elbow", 30, 25)
        wait(lambda: server.state(0)["version"] > before[0]["version"], what="the drag")
        page.screenshot(path=str(tmp_path / "multiview.png"))
        after = {c: state(server, 0, c) for c in range(4)}
        np.testing.assert_allclose(after[0]["bone_lengths_m"], before[0]["bone_lengths_m"], atol=1e-9)
        k = after[0]["handles"].index("right_elbow")
        for c in range(1, 4):  # the same 3D change, reprojected in the other views
            moved = np.linalg.norm(np.array(after[c]["handles_px"][k]) - np.array(before[c]["handles_px"][k]))
            assert moved > 2, f"camera {c}"
        thumbs.first.click()  # edit in another view
        wait(lambda: "/frame/1/" in (page.locator("#frame-view img").first.get_attribute("src") or ""),
              what="the main view to switch to camera 1")
        # the same joint dragged in two views: placed where the two drags' rays meet (issue 23). The wrist (two-bone
        # IK reaches a 3D point within the arm's reach) dragged in camera 1, then in camera 0
        page.wait_for_timeout(500)
        kw = after[0]["handles"].index("right_wrist")
        v = server.state(0)["version"]
        drag(page, "right_wrist", -15, 10)
        wait(lambda: server.state(0)["version"] == v + 1, what="the wrist's drag in camera 1")
        put1 = np.array(state(server, 0, 1)["handles_px"][kw])  # where camera 1's drag put it
        page.locator("img[src*='thumb=1']:visible").first.click()  # back to camera 0
        wait(lambda: "/frame/0/" in (page.locator("#frame-view img").first.get_attribute("src") or ""),
              what="the main view to switch back to camera 0")
        page.wait_for_timeout(500)
        mid = state(server, 0, 0)
        img = page.locator("#frame-view img").first.bounding_box()
        assert img is not None
        s0 = img["height"] / 1920
        target0 = np.array(mid["handles_px"][kw]) + np.array([20, -15]) / s0
        drag(page, "right_wrist", 20, -15)
        wait(lambda: server.state(0)["version"] == v + 2, what="the wrist's drag in camera 0")
        wait(lambda: "placed from two views" in page.inner_text("body"), what="the two-view notice")
        final = {c: state(server, 0, c) for c in (0, 1)}
        e0 = np.linalg.norm(np.array(final[0]["handles_px"][kw]) - target0)
        e0_before = np.linalg.norm(np.array(mid["handles_px"][kw]) - target0)
        e1 = np.linalg.norm(np.array(final[1]["handles_px"][kw]) - put1)
        print(f"two-view placement: camera 0 {e0:.1f} px from its drag (was {e0_before:.1f}), camera 1 {e1:.1f} px "
              "from its drag")
        assert e0 < e0_before and e1 < e0_before  # both clicks count: the point moved towards the second, kept near the first
        np.testing.assert_allclose(final[0]["bone_lengths_m"], before[0]["bone_lengths_m"], atol=1e-9)
        print(f"\nmulti-view screenshot: {tmp_path / 'multiview.png'}")
    finally:
        server.stop()


def test_two_tabs_do_not_lose_each_others_edits(video, tmp_path, browser):
    port = free_port()
    server = Server(video, tmp_path / "edit", port)
    server.start()
    try:
        tabs = [browser.new_page(viewport={"width": 1400, "height": 1000}) for _ in range(2)]
        for tab in tabs:
            tab.goto(server.url())
            tab.wait_for_selector("#h-left_wrist", timeout=30000)
            snap_off(tab)  # (the second tab opens with the first tab's choice: it is kept in the session)
        before = server.state(0)
        old = tabs[1].locator("#h-left_wrist").get_attribute("cx")
        drag(tabs[0], "left_wrist", 40, -30)
        wait(lambda: server.state(0)["version"] == before["version"] + 1, what="tab 1's edit")
        # tab 2 is redrawn with tab 1's edit (pushed), and its own drag starts from it
        tabs[1].wait_for_function(f"document.querySelector('#h-left_wrist') && "
                                  f"document.querySelector('#h-left_wrist').getAttribute('cx') !== '{old}'",
                                  timeout=5000)
        drag(tabs[1], "right_elbow", -25, 20)
        wait(lambda: server.state(0)["version"] == before["version"] + 2, what="tab 2's edit")
        after = server.state(0)
        P0, P1 = np.array(before["positions_m"]), np.array(after["positions_m"])
        for joint in ("left_wrist", "right_elbow"):  # both edits are in the session
            k = after["joints"].index(joint)
            assert np.linalg.norm(P1[k] - P0[k]) > 0.01, joint
        np.testing.assert_allclose(after["bone_lengths_m"], before["bone_lengths_m"], atol=1e-9)
        tabs[0].reload()  # and tab 1 shows tab 2's edit after a reload
        tabs[0].wait_for_selector("#h-right_elbow", timeout=30000)
        x, y = handle_centre(tabs[0], "right_elbow")
        img = tabs[0].locator("#frame-view img").first.bounding_box()
        assert img is not None
        scale = img["height"] / 1920
        want = np.array(after["handles_px"])[after["handles"].index("right_elbow")]
        assert abs((x - img["x"]) / scale - want[0]) < 3 and abs((y - img["y"]) / scale - want[1]) < 3
    finally:
        server.stop()


def test_editor_answers_while_a_propagation_runs(video, tmp_path, browser):
    """Propagation runs off the event loop: requests are answered while it works (issue 11, load)."""
    port = free_port()
    server = Server(video, tmp_path / "edit", port)
    server.start()
    try:
        page = open_editor(browser, server)
        edit(page, server, "left_wrist", 40, -30)
        v, frame30 = server.state(0)["version"], server.state(30)["positions_m"]
        page.get_by_label("τ frames").fill("60")
        page.locator("#propagate").click()
        start, answered, latencies = time.perf_counter(), 0, []
        while time.perf_counter() - start < 120:
            t0 = time.perf_counter()
            state = server.state(30)
            latencies.append(time.perf_counter() - t0)
            if state["version"] > v:  # the propagation's edit landed
                break
            answered += 1
            time.sleep(0.02)
        took = time.perf_counter() - start
        assert state["version"] == v + 1, "the propagation did not finish"
        assert not np.allclose(state["positions_m"], frame30)  # the edit reached frame 30 of the 60
        print(f"\npropagation over 60 frames took {took:.1f} s; {answered} requests answered meanwhile, "
              f"latency median {statistics.median(latencies) * 1e3:.0f} ms, max {max(latencies) * 1e3:.0f} ms")
        assert answered >= 3  # the server kept answering while the propagation ran
    finally:
        server.stop()


def _errors_to_detections(state: dict) -> float:
    """Mean px distance of the handles to the frame's own detections (the handles the detector gives)."""
    h = np.array(state["handles_px"], float)
    d = np.array([[np.nan if v is None else v for v in row] for row in state["detections_px"]], float)
    return float(np.nanmean(np.linalg.norm(h - d, axis=-1)))


def test_depth_tools_and_a_propagation_that_follows_the_person(video, tmp_path, browser):
    """Issue 23 in the browser: a wrist put on its detection at frame 39 of the moving arm, propagated τ = 5:
    no propagated frame ends farther from its detections, frame 45 joins without a jump beyond the video's own
    motion and the notice says what changed; a side-view drag changes a joint's depth only; a flip keeps its image
    position and the bone lengths."""
    port = free_port()
    server = Server(video, tmp_path / "edit", port)
    server.start()
    try:
        page = open_editor(browser, server)
        t_f, tau = 39, 5
        for _ in range(t_f):
            page.keyboard.press("ArrowRight")
        wait(lambda: "frame" in page.inner_text("body") and f"({t_f + 1}/" in page.inner_text("body"),
              what="frame 39")
        before = {t: server.state(t) for t in range(t_f, t_f + tau + 2)}
        k = before[t_f]["handles"].index("left_wrist")
        det = np.array(before[t_f]["detections_px"][k], float)
        hand = np.array(before[t_f]["handles_px"][k], float)
        img = page.locator("#frame-view img").first.bounding_box()
        assert img is not None
        scale = img["height"] / 1920
        drag(page, "left_wrist", *((det - hand) * scale))
        wait(lambda: server.state(t_f)["version"] == before[t_f]["version"] + 1, what="the wrist drag")
        corrected = server.state(t_f)
        assert _errors_to_detections(corrected) < _errors_to_detections(before[t_f])
        page.get_by_label("τ frames").fill(str(tau))
        page.locator("#propagate").click()
        wait(lambda: server.state(t_f + 1)["version"] == corrected["version"] + 1, timeout_s=60,
              what="the propagation")
        wait(lambda: "propagated" in page.inner_text("#propagation-notice"), what="the propagation's notice")
        notice = page.inner_text("#propagation-notice")
        assert "propagated to" in notice and "2D px to the detections" in notice, notice
        after = {t: server.state(t) for t in range(t_f + 1, t_f + tau + 2)}
        for t in range(t_f + 1, t_f + tau + 1):
            assert _errors_to_detections(after[t]) <= _errors_to_detections(before[t]) + 1e-6, t
        moved = [t for t in range(t_f + 1, t_f + tau + 1)
                 if not np.allclose(after[t]["positions_m"], before[t]["positions_m"])]
        assert moved, "the correction reached no frame"
        end = t_f + tau
        h = {t: np.array(after[t]["handles_px"]) for t in (end, end + 1)}
        h0 = {t: np.array(before[t]["handles_px"]) for t in (end, end + 1)}
        jump, own = np.linalg.norm(h[end + 1] - h[end], axis=-1).max(), np.linalg.norm(h0[end + 1] - h0[end],
                                                                                          axis=-1).max()
        assert jump <= own + 0.1 * np.linalg.norm(det - hand) + 1.0, (jump, own)
        np.testing.assert_allclose(after[end + 1]["positions_m"], before[end + 1]["positions_m"])  # outside
        # the side view: the wrist dragged 5 cm in depth towards its elbow (which bends), its image position kept
        state = server.state(t_f)
        names = state["joints"]
        wrist, elbow = names.index("left_wrist"), names.index("left_elbow")
        P = np.array(state["positions_m"])
        step = float(np.clip(P[elbow, 2] - P[wrist, 2], -0.05, 0.05))
        side = page.locator("#side-view img").first.bounding_box()
        assert side is not None
        s = side["width"] / 220 * 100.0  # 220 px show 2.2 m
        x0 = side["x"] + side["width"] / 2 + (P[wrist, 2] - P[0, 2]) * s
        y0 = side["y"] + side["height"] / 2 + (P[wrist, 1] - P[0, 1]) * s
        page.mouse.move(x0, y0)
        page.mouse.down()
        page.mouse.move(x0 + step * s, y0, steps=4)
        page.mouse.up()
        wait(lambda: server.state(t_f)["version"] == state["version"] + 1, what="the side-view drag")
        now = server.state(t_f)
        kh = state["handles"].index("left_wrist")
        assert np.abs(np.array(now["handles_px"][kh]) - state["handles_px"][kh]).max() < 0.5
        assert abs(now["positions_m"][wrist][2] - (P[wrist, 2] + step)) < 0.012  # the mouse's pixel grid: 1 cm
        np.testing.assert_allclose(now["bone_lengths_m"], state["bone_lengths_m"], atol=1e-9)
        # the flip: the joint most in front of or behind its parent selected (pressed without moving), flipped
        parent = {"left_wrist": "left_elbow", "right_wrist": "right_elbow", "left_ankle": "left_knee",
                  "right_ankle": "right_knee", "left_elbow": "left_shoulder", "right_elbow": "right_shoulder"}
        Pn, names = np.array(now["positions_m"]), now["joints"]
        joint = max(parent, key=lambda j: abs(Pn[names.index(j), 2] - Pn[names.index(parent[j]), 2]))
        x, y = handle_centre(page, joint)
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.up()
        page.locator("#flip").click()
        wait(lambda: server.state(t_f)["version"] == now["version"] + 1, what="the flip")
        flipped = server.state(t_f)
        e, ke = flipped["joints"].index(joint), flipped["handles"].index(joint)
        assert np.abs(np.array(flipped["handles_px"][ke]) - now["handles_px"][ke]).max() < 2.0
        assert np.linalg.norm(np.array(flipped["positions_m"][e]) - now["positions_m"][e]) > 0.01
        np.testing.assert_allclose(flipped["bone_lengths_m"], now["bone_lengths_m"], atol=1e-9)
        page.screenshot(path=str(tmp_path / "depth_tools.png"))
    finally:
        server.stop()
