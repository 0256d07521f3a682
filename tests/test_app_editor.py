"""The editor as people work in it (issue 28), in chromium: every person, every view, nothing lost, nothing frozen.

The input is what `make demo` leaves: the Pose2Sim two-person demo reconstructed with its calibration (an output
folder with reconstruction.json), opened with `polypose edit OUT` exactly as the README says. Screenshots of each
state go to the test's temporary folder (printed with ``pytest -s``).
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from editor_driver import CHROMIUM, Server, drag, edit, free_port, handle_centre, open_editor, wait

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")


def _shots(tmp_path: Path) -> Path:
    shots = tmp_path / "screenshots"
    shots.mkdir(exist_ok=True)
    return shots


def _moved(a: dict, b: dict, joint: str) -> float:
    k = a["joints"].index(joint)
    return float(np.linalg.norm(np.array(a["positions_m"][k]) - np.array(b["positions_m"][k])))


def test_every_person_has_their_own_session(demo_out, tmp_path, browser):
    """`polypose edit OUT --person 1` after person 0 was edited edits person 1; both are drawn; the page switches
    between them; person 0's edit is still there."""
    shots = _shots(tmp_path)
    first = Server(demo_out, None, free_port(), args=("--person", "0"), logs=tmp_path)
    first.start()
    try:
        page = open_editor(browser, first)
        assert "person 0" in page.inner_text("#header") and "cam01" in page.inner_text("#header")
        assert page.locator("#other-1").count() == 1  # the other person, dimmed, under the edited one
        before0 = first.state(0)
        drag(page, "left_wrist", 30, -25)
        wait(lambda: first.state(0)["version"] == before0["version"] + 1, what="person 0's edit")
        edited0 = first.state(0)
        assert _moved(edited0, before0, "left_wrist") > 0.02
        page.screenshot(path=str(shots / "people_1_person0_edited.png"))
    finally:
        first.stop(signal.SIGINT)
    second = Server(demo_out, None, free_port(), args=("--person", "1"), logs=tmp_path)
    second.start()
    try:
        assert "(person 1)" in second.output
        page = open_editor(browser, second)
        wait(lambda: "person 1" in page.inner_text("#header"), what="the header to name person 1")
        assert page.locator("#other-0").count() == 1
        s1 = second.state(0)
        assert s1["person"] == 1 and s1["people"] == {"0": 100, "1": 100}
        np.testing.assert_allclose(second.state(0, person=0)["positions_m"], edited0["positions_m"], atol=1e-9)
        drag(page, "right_elbow", -25, 20)
        wait(lambda: second.state(0, person=1)["version"] == s1["version"] + 1, what="person 1's edit")
        assert _moved(second.state(0, person=1), s1, "right_elbow") > 0.01
        page.screenshot(path=str(shots / "people_2_person1_edited.png"))
        page.locator("#person-0").click()  # switch in the page
        wait(lambda: "person 0" in page.inner_text("#header"), what="the switch to person 0")
        shown = page.inner_text("#header").split("camera ")[1].split()[0]
        assert shown in page.inner_text("#camera-select")  # the selector names the camera the header names
        wait(lambda: page.locator("#other-1").count() == 1, what="person 1 drawn dimmed")
        v0 = second.state(0, person=0)["version"]
        drag(page, "right_knee", 15, 10)
        wait(lambda: second.state(0, person=0)["version"] == v0 + 1, what="the edit after the switch")
        after = second.state(0, person=0)
        assert _moved(after, edited0, "left_wrist") < 1e-9 and _moved(after, edited0, "right_knee") > 0.005
        page.screenshot(path=str(shots / "people_3_switched_back.png"))
    finally:
        second.stop()
    folder = demo_out / "edit"
    assert (folder / "p0" / "edit.sqlite").is_file() and (folder / "p1" / "edit.sqlite").is_file()
    print(f"\nscreenshots: {shots}")


def test_one_writer_and_the_database_file_alone_is_the_session(demo_out, tmp_path, browser):
    """A second `polypose edit` on a held session exits 2 naming the holder; after SIGINT the .sqlite file copied
    alone reopens with every edit; --read-only opens it for looking."""
    folder = tmp_path / "edit"
    server = Server(demo_out, folder, free_port(), logs=tmp_path)
    server.start()
    try:
        page = open_editor(browser, server)
        edit(page, server, "left_wrist", 35, -30)
        edited = edit(page, server, "right_ankle", -15, 12)
        second = subprocess.run([sys.executable, "-m", "polypose.cli", "edit", str(demo_out), "--session-dir",
                                 str(folder), "--port", str(free_port())], capture_output=True, text=True,
                                timeout=120)
        said = second.stdout + second.stderr
        assert second.returncode == 2, said
        assert f"pid {server.proc.pid}" in said and f"127.0.0.1:{server.port}" in said and "--read-only" in said
        assert len(said.strip().splitlines()) == 1 and "Traceback" not in said
        looker = Server(demo_out, folder, free_port(), args=("--read-only",), logs=tmp_path)
        looker.start()
        try:
            seen = looker.state(0)
            assert seen["read_only"] and seen["version"] == edited["version"]
            np.testing.assert_allclose(seen["positions_m"], edited["positions_m"], atol=1e-9)
        finally:
            looker.stop()
    finally:
        server.stop(signal.SIGINT)  # a clean Ctrl-C
    alone = tmp_path / "copied"
    alone.mkdir()
    db = folder / f"p{edited['person']}" / "edit.sqlite"
    shutil.copy(db, alone / "edit.sqlite")  # the database file alone: no -wal, no -shm
    from polypose.edit.log import EditLog
    from polypose.edit.session import EditSession

    copy = EditSession(EditLog(alone / "edit.sqlite", read_only=True))
    assert copy.version == edited["version"] and len(copy.log.records()) == 2
    np.testing.assert_allclose(copy.positions(0), edited["positions_m"], atol=1e-9)


def test_export_leaves_the_page_answering(demo_out, tmp_path, browser):
    """Export of the two-person demo runs off the event loop: key presses during it are answered while it runs
    (in the same time as without an export, within a bound far below the export's ~10 s); the files read back, the
    edited frame marked as estimated, everything else as reconstructed.

    The issue's 200 ms is a timing target, measured by `make bench-editor` (bench/RESULTS_editor.md) and printed
    here, not asserted: chromium, the server, the export and the test share these 2 cores.
    """
    from polypose.io.reconstruction import read_reconstruction
    from polypose.reconstruction import JointStatus

    folder = tmp_path / "edit"
    server = Server(demo_out, folder, free_port(), logs=tmp_path)
    server.start()
    try:
        page = open_editor(browser, server)
        edited = edit(page, server, "left_wrist", 35, -30)
        idle = []
        for k in range(2):  # the same key press without an export, for comparison
            t0 = time.perf_counter()
            page.keyboard.press("ArrowRight" if k == 0 else "ArrowLeft")
            page.wait_for_function(f"document.body.innerText.includes('({2 - k}/100)')", timeout=10000)
            idle.append((time.perf_counter() - t0) * 1e3)
        page.locator("#export").click()
        page.wait_for_timeout(300)  # the export has started (its notice is up)
        answers = []
        for k in range(3):
            t0 = time.perf_counter()
            page.keyboard.press("ArrowRight")
            page.wait_for_function(f"document.body.innerText.includes('({k + 2}/100)')", timeout=10000)
            answers.append((time.perf_counter() - t0) * 1e3)
        exports = folder / "exports"
        busy = not (exports / "edited.bvh").is_file() and not any(exports.glob("edited*.bvh"))
        wait(lambda: "exported:" in page.inner_text("#status"), timeout_s=120, what="the export")
        print(f"\nkey presses during the export answered in {', '.join(f'{a:.0f}' for a in answers)} ms, "
              f"without one {', '.join(f'{a:.0f}' for a in idle)} ms (export still running after them: {busy})")
        assert busy, "the export ended before the key presses: it did not run off the event loop, or was too short"
        assert max(answers) < 2000  # answered during the export (a blocked loop answers after it, ~10 s)
        page.screenshot(path=str(_shots(tmp_path) / "export_done.png"))
    finally:
        server.stop()
    src = read_reconstruction(demo_out / "reconstruction.json")
    out = read_reconstruction(exports / "reconstruction.json")
    assert list(out.person_ids) == list(src.person_ids)
    assert out.provenance["edited_frames"] == {str(edited["person"]): [0]}
    k = list(out.person_ids).index(edited["person"])
    other = 1 - k
    np.testing.assert_array_equal(out.points_3d[:, other], src.points_3d[:, other])  # the other person untouched
    np.testing.assert_array_equal(out.points_3d[1:, k], src.points_3d[1:, k])  # the frames nobody edited
    assert set(np.unique(out.status[0, k])) <= {JointStatus.ESTIMATED, JointStatus.MISSING}
    wrist = out.skeleton.index("left_wrist")
    want = np.array(edited["positions_m"])[edited["joints"].index("left_wrist")]
    np.testing.assert_allclose(out.points_3d[0, k, wrist], want, atol=1e-9)
    trcs = sorted(exports.glob("edited*.trc"))
    assert len(trcs) == 2 and all(p.read_text().startswith("PathFileType") for p in trcs)
    assert all(p.read_text().startswith("HIERARCHY") for p in exports.glob("edited*.bvh"))


def test_calibrated_views_are_named_and_say_how_far_the_pose_is(demo_out, tmp_path, browser):
    """Camera names, the per-view disagreement with the detections (it grows after a deliberately wrong drag),
    camera mode explaining itself, snapping hidden, a large second view."""
    server = Server(demo_out, tmp_path / "edit", free_port(), logs=tmp_path)
    server.start()
    shots = _shots(tmp_path)
    try:
        page = open_editor(browser, server)
        for name in ("cam02", "cam03", "cam04"):
            assert page.locator(f"#thumb-{name}").inner_text() == name
        assert "cam01" in page.inner_text("#camera-select")
        assert page.locator("#second-view img").count() == 1
        assert not page.locator("#auto-snap").is_visible()
        before = server.state(0)
        d0 = before["disagreement_px"]
        assert set(d0) == {"cam01", "cam02", "cam03", "cam04"} and all(v is not None for v in d0.values()), d0
        text0 = page.inner_text("#view-disagreement")
        assert f"cam01 {d0['cam01']:.1f}" in text0, text0
        drag(page, "left_wrist", 60, 45)  # away from where the person's wrist is
        wait(lambda: server.state(0)["version"] == before["version"] + 1, what="the wrong drag")
        d1 = server.state(0)["disagreement_px"]
        print(f"\ndisagreement (mean px) before {d0}, after a wrong drag {d1}")
        assert d1["cam01"] > d0["cam01"] + 3
        wait(lambda: f"cam01 {d1['cam01']:.1f}" in page.inner_text("#view-disagreement"), what="the new figure")
        page.screenshot(path=str(shots / "calibrated_disagreement.png"))
        page.locator("#mode").get_by_role("button", name="camera").click()
        wait(lambda: "calibrated" in page.inner_text("#mode-note"), what="camera mode's explanation")
        assert page.locator("#camera-box").count() == 0
        page.screenshot(path=str(shots / "calibrated_camera_mode.png"))
    finally:
        server.stop()


def _image_box(page) -> dict:
    box = page.locator("#frame-view img").first.bounding_box()
    assert box is not None
    return box


def _scale(page, server: Server, a: str = "left_wrist", b: str = "right_ankle") -> float:
    """Display px per image px of the main view, from two handles on screen and in the API."""
    st = server.state(0)
    pa, pb = (np.array(st["handles_px"][st["handles"].index(j)]) for j in (a, b))
    sa, sb = (np.array(handle_centre(page, j)) for j in (a, b))
    return float(np.linalg.norm(sa - sb) / np.linalg.norm(pa - pb))


def test_zoom_and_pan_keep_the_image_under_the_cursor(demo_out, tmp_path, browser):
    """Wheel zoom and background-drag pan keep the handles under the cursor within 2 px; a drag while zoomed
    moves the joint to the same image position as the same drag unzoomed."""
    server = Server(demo_out, tmp_path / "edit", free_port(), logs=tmp_path)
    server.start()
    shots = _shots(tmp_path)
    try:
        page = open_editor(browser, server)
        fit = _scale(page, server)
        x, y = handle_centre(page, "left_wrist")
        page.mouse.move(x, y)
        for k in range(3):
            old = page.locator("#h-right_ankle").get_attribute("cx")
            page.mouse.wheel(0, -120)
            page.wait_for_function(f"document.querySelector('#h-right_ankle').getAttribute('cx') !== '{old}'",
                                   timeout=5000)
            page.wait_for_timeout(200)
            hx, hy = handle_centre(page, "left_wrist")
            assert abs(hx - x) < 2 and abs(hy - y) < 2, (k, hx - x, hy - y)
        zoomed = _scale(page, server)
        assert zoomed == pytest.approx(fit * 1.25 ** 3, rel=0.03)
        page.screenshot(path=str(shots / "zoom_1_wheel.png"))
        img = _image_box(page)
        bx, by = img["x"] + img["width"] - 15, img["y"] + 15  # the background, far from both people's joints
        start = handle_centre(page, "left_wrist")
        page.mouse.move(bx, by)
        page.mouse.down()
        page.mouse.move(bx - 40, by + 30, steps=5)
        page.mouse.up()
        page.wait_for_timeout(500)
        moved = np.array(handle_centre(page, "left_wrist")) - start
        print(f"\nfit {fit:.3f} → zoomed {zoomed:.3f} display px per image px; pan moved the wrist {moved}")
        assert np.abs(moved - [-40, 30]).max() < 2, moved
        page.screenshot(path=str(shots / "zoom_2_panned.png"))
        st = server.state(0)
        k = st["handles"].index("left_wrist")
        target = np.array(st["handles_px"][k]) + np.array([-18.0, 14.0]) / zoomed
        drag(page, "left_wrist", -18, 14)
        wait(lambda: server.state(0)["version"] == st["version"] + 1, what="the zoomed drag")
        put_zoomed = np.array(server.state(0)["handles_px"][k])
        page.keyboard.press("Control+z")
        wait(lambda: server.state(0)["version"] == st["version"] + 2, what="undo")
        page.locator("#zoom-reset").click()
        wait(lambda: abs(_scale(page, server) - fit) < 0.01 * fit, what="the whole frame again")
        img = _image_box(page)
        hx, hy = handle_centre(page, "left_wrist")
        gx, gy = img["x"] + target[0] * fit, img["y"] + target[1] * fit
        page.mouse.move(hx, hy)
        page.mouse.down()
        page.mouse.move(gx, gy, steps=6)
        page.mouse.up()
        wait(lambda: server.state(0)["version"] == st["version"] + 3, what="the unzoomed drag")
        put_whole = np.array(server.state(0)["handles_px"][k])
        print(f"zoomed drag put the wrist at {put_zoomed} px, the same drag unzoomed at {put_whole} (target "
              f"{target})")
        assert np.linalg.norm(put_zoomed - target) < 1.5  # where the cursor let go, in image px
        assert np.linalg.norm(put_zoomed - put_whole) < 1.0 / fit + 0.5  # one screen px of the whole view
        page.locator("#fit-person").click()
        wait(lambda: _scale(page, server) > 1.5 * fit, what="the crop around the person")
        page.screenshot(path=str(shots / "zoom_3_fit_person.png"))
    finally:
        server.stop()


def test_reload_keeps_the_view_and_a_second_tab_follows(demo_out, tmp_path, browser):
    """A reload keeps frame, camera, person, τ; an edit in one tab shows in the other within 1 s."""
    server = Server(demo_out, tmp_path / "edit", free_port(), logs=tmp_path)
    server.start()
    try:
        page = open_editor(browser, server)
        page.locator("#person-1").click()
        wait(lambda: "person 1" in page.inner_text("#header"), what="person 1")
        for _ in range(4):
            page.keyboard.press("ArrowRight")
        wait(lambda: "(5/100)" in page.inner_text("body"), what="frame index 4")
        page.locator("img[src*='thumb=1']:visible").nth(1).click()  # cam03
        wait(lambda: "cam03" in page.inner_text("#header"), what="camera cam03")
        page.get_by_label("τ frames").fill("9")
        page.keyboard.press("Tab")
        wait(lambda: json.loads((tmp_path / "edit" / "ui.json").read_text())["people"]["1"]["tau"] == 9,
             what="τ kept")
        page.reload()
        page.wait_for_selector("#h-left_wrist", timeout=30000)
        header = page.inner_text("#header")
        assert "person 1" in header and "cam03" in header, header
        assert "(5/100)" in page.inner_text("body")
        assert page.get_by_label("τ frames").input_value() == "9"
        other = browser.new_page(viewport={"width": 1400, "height": 1000})
        other.goto(server.url())
        other.wait_for_selector("#h-left_wrist", timeout=30000)
        assert "person 1" in other.inner_text("#header")
        old = other.locator("#h-left_wrist").get_attribute("cx")
        v = server.state(4, person=1)["version"]
        drag(page, "left_wrist", 30, 20)
        t0 = time.perf_counter()
        wait(lambda: server.state(4, person=1)["version"] == v + 1, what="the edit")
        other.wait_for_function(f"document.querySelector('#h-left_wrist').getAttribute('cx') !== '{old}'",
                                timeout=5000)
        took = time.perf_counter() - t0
        print(f"\nthe second tab showed the first tab's edit {took * 1e3:.0f} ms after it was recorded")
        assert took < 1.0
        other.screenshot(path=str(_shots(tmp_path) / "second_tab.png"))
    finally:
        server.stop()


def test_the_command_line_says_what_is_wrong_before_it_starts(demo_out, tmp_path):
    """Out-of-range and busy ports are one line and exit 2, before anything is prepared or 'ready' printed."""
    import socket

    run = [sys.executable, "-m", "polypose.cli", "edit", str(demo_out), "--session-dir", str(tmp_path / "edit")]
    out = subprocess.run([*run, "--port", "99999"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "99999" in out.stderr and "1 to 65535" in out.stderr
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = subprocess.run([*run, "--port", str(port)], capture_output=True, text=True, timeout=60)
    said = out.stdout + out.stderr
    assert out.returncode == 2 and str(port) in said and "--port" in said and "NiceGUI ready" not in said, said
    assert not (tmp_path / "edit").exists()  # nothing was prepared
