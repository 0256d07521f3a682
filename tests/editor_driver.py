"""Driving the real editor in tests: `polypose edit` in a subprocess, chromium through Playwright, the mouse.

Shared by the browser tests (tests/test_app_*.py); nothing here is a test.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    """`polypose edit INPUT` (a video or a session folder) in a subprocess."""

    def __init__(self, video: Path, folder: Path | None, port: int, host: str = "127.0.0.1",
                 args: tuple[str, ...] = (), logs: Path | None = None) -> None:
        self.video, self.folder, self.port, self.host, self.args = video, folder, port, host, args
        self.logs = logs or (folder.parent if folder is not None else video.parent)
        self.proc: subprocess.Popen[str] | None = None
        self.output = ""

    def start(self, timeout_s: float = 240.0) -> None:
        cmd = [sys.executable, "-m", "polypose.cli", "edit", str(self.video), "--port", str(self.port), "--host",
               self.host, *(["--session-dir", str(self.folder)] if self.folder is not None else []), *self.args]
        log = self.logs / f"server_{self.port}_{time.time_ns()}.log"
        self.log = log
        with open(log, "w") as out:
            # a plain process: NiceGUI changes its behaviour when it sees pytest's variable
            env = {k: v for k, v in os.environ.items() if k != "PYTEST_CURRENT_TEST"}
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, text=True,
                                         env={**env, "PYTHONUNBUFFERED": "1"})
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            self.output = log.read_text()
            if self.proc.poll() is not None:
                raise RuntimeError(f"the editor exited: {self.output}")
            if "ready" in self.output:
                try:
                    with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                        return
                except OSError:
                    pass
            time.sleep(0.3)
        raise TimeoutError(f"the editor did not start: {self.output}")

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    def url(self, path: str = "/") -> str:
        return f"http://127.0.0.1:{self.port}{path}"

    def state(self, t: int = 0, camera: int = 0, person: int | None = None) -> dict:
        q = f"t={t}&camera={camera}" + (f"&person={person}" if person is not None else "")
        with urllib.request.urlopen(self.url(f"/polypose/api/state?{q}"), timeout=10) as r:
            return json.loads(r.read())


def wait(pred, timeout_s: float = 15.0, what: str = "condition") -> None:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if pred():
            return
        time.sleep(0.1)
    raise TimeoutError(f"timed out waiting for {what}")


def handle_centre(page, joint: str, timeout_s: float = 5.0) -> tuple[float, float]:
    """The handle's centre on screen (waiting out a redraw: the overlay is replaced whole when the pose changes)."""
    deadline = time.time() + timeout_s
    while True:
        box = page.locator(f"#h-{joint}").bounding_box()
        if box is not None:
            return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        assert time.time() < deadline, f"no handle #h-{joint} on the page"
        time.sleep(0.05)


TRIP_PROBE = """() => {
  window.__trips = []; window.__pending = false;
  const el = document.querySelector('#frame-view');
  el.addEventListener('mousemove', () => { window.__last = performance.now(); window.__pending = true; }, true);
  new MutationObserver(() => {
    if (window.__pending) { window.__trips.push(performance.now() - window.__last); window.__pending = false; }
  }).observe(el, {subtree: true, childList: true, attributes: true, characterData: true});
}"""


def drag(page, joint: str, dx: float, dy: float, steps: int = 8) -> list[float]:
    """Drag a handle with the mouse; the browser-side round trips in ms (mousemove event → overlay redrawn)."""
    x, y = handle_centre(page, joint)
    page.mouse.move(x, y)
    page.mouse.down()
    page.wait_for_timeout(300)  # the press redraws the selection; measure the moves only
    page.evaluate(TRIP_PROBE)
    for k in range(1, steps + 1):
        old = page.locator(f"#h-{joint}").get_attribute("cx")
        page.mouse.move(x + dx * k / steps, y + dy * k / steps)
        with contextlib.suppress(Exception):  # the constraint may keep the handle where it was for a step
            page.wait_for_function(f"document.querySelector('#h-{joint}') && "
                                   f"document.querySelector('#h-{joint}').getAttribute('cx') !== '{old}'",
                                   timeout=3000)
    page.mouse.up()
    return [float(v) for v in page.evaluate("window.__trips")]


def state(server: Server, t: int, camera: int) -> dict:
    with urllib.request.urlopen(server.url(f"/polypose/api/state?t={t}&camera={camera}"), timeout=10) as r:
        return json.loads(r.read())


def open_editor(browser, server: Server):
    """A page on the editor, its handles drawn, auto-snap off (the edits are the drags alone)."""
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.goto(server.url())
    page.wait_for_selector("#h-left_wrist", timeout=30000)
    snap_off(page)
    return page


def snap_off(page) -> None:
    """Turn auto-snap off where it is on (a single video; a calibrated rig has no masks to snap to)."""
    box = page.locator("#auto-snap")
    if box.is_visible() and box.get_attribute("aria-checked") == "true":
        box.click()
        wait(lambda: box.get_attribute("aria-checked") == "false", what="auto-snap off")


def edit(page, server: Server, joint: str, dx: float, dy: float, person: int | None = None) -> dict:
    """Drag a handle and wait until the server recorded it (one new version); the state after it (frame 0)."""
    v = server.state(0, person=person)["version"]
    drag(page, joint, dx, dy)
    wait(lambda: server.state(0, person=person)["version"] == v + 1, what=f"the {joint} drag to be recorded")
    return server.state(0, person=person)
