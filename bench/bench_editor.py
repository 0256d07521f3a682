"""Editor benchmark: how fast the browser editor answers a frame step, alone and while an export runs.

    python bench/bench_editor.py --out bench/RESULTS_editor.md [--input out/demo] [--presses 20]

A real `polypose edit INPUT` (the two-person demo's reconstruction, 4 calibrated cameras: `make demo` writes it)
in a subprocess and Debian's chromium through Playwright, on this machine's cores. A key press (→, the next
frame) is timed three ways:

- **label** — in the page: keydown → the frame label shows the new frame (the server answered the press);
- **frame** — in the page: keydown → the new frame's image has loaded in the main view (what the user waits for);
- **round trip** — in the driver: Playwright's key press → it sees the new label (adds the driver's own latency).

First with nothing else running, then while the editor exports (reconstruction, TRC, BVH of both people; the
export is started again whenever it ends, and only presses made while one runs are counted). The issue's target:
a key press during an export is answered within 200 ms.
"""

from __future__ import annotations

import argparse
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from editor_driver import CHROMIUM, Server, free_port, open_editor

PROBE = """() => {
  window.__presses = [];
  document.addEventListener('keydown', () => {
    window.__cur = {t0: performance.now(), label: null, frame: null};
    window.__presses.push(window.__cur);
  }, true);
  new MutationObserver(() => { const c = window.__cur; if (c && c.label === null) c.label = performance.now() - c.t0; })
    .observe(document.querySelector('#frame-label'), {subtree: true, childList: true, characterData: true});
  document.querySelector('#frame-view').addEventListener('load', () => {
    const c = window.__cur; if (c && c.frame === null) c.frame = performance.now() - c.t0; }, true);
}"""


def _exporting(page) -> bool:
    """Whether the export's notice ("exporting: …", until it ends) is up."""
    return "exporting: the reconstruction" in page.inner_text("body")


def presses(page, n: int, during_export: bool, gap_ms: int) -> dict[str, list[float]]:
    """``n`` frame steps (→, or ← once the end is near); their latencies in ms."""
    out: dict[str, list[float]] = {"label": [], "frame": [], "round trip": [], "exports": []}
    while len(out["label"]) < n:
        if during_export and not _exporting(page):
            out["exports"].append(1.0)
            page.locator("#export").click()
            page.wait_for_function("document.body.innerText.includes('exporting: the reconstruction')")
        label = page.inner_text("#frame-label")
        key = "ArrowRight" if "(9" not in label else "ArrowLeft"
        page.evaluate("window.__cur = null")
        t0 = time.perf_counter()
        page.keyboard.press(key)
        page.wait_for_function(f"document.querySelector('#frame-label').innerText !== {label!r}", timeout=20000)
        trip = (time.perf_counter() - t0) * 1e3
        page.wait_for_timeout(gap_ms)  # the image loads, the full redraw follows
        rec = page.evaluate("window.__cur")
        if during_export and not _exporting(page):  # the export ended during this press: not counted
            continue
        out["round trip"].append(trip)
        out["label"].append(rec["label"])
        if rec["frame"] is not None:
            out["frame"].append(rec["frame"])
    return out


def _row(what: str, kind: str, xs: list[float], target: str) -> str:
    a = np.array(xs)
    return (f"| {what} | {kind} | {len(a)} | {np.median(a):.0f} | {np.percentile(a, 95):.0f} | {a.max():.0f} | "
            f"{target} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/RESULTS_editor.md"))
    ap.add_argument("--input", type=Path, default=Path("out/demo"))
    ap.add_argument("--presses", type=int, default=20)
    ap.add_argument("--gap-ms", type=int, default=250, help="pause after each press (a person stepping quickly)")
    args = ap.parse_args()
    if not (args.input / "reconstruction.json").is_file():
        sys.exit(f"bench_editor: {args.input}/reconstruction.json not found: run `make demo` first")
    from playwright.sync_api import sync_playwright

    work = Path(tempfile.mkdtemp(prefix="bench_editor_"))
    server = Server(args.input.resolve(), work / "edit", free_port(), logs=work)
    t0 = time.perf_counter()
    server.start()
    ready_s = time.perf_counter() - t0
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = open_editor(browser, server)
            page.wait_for_timeout(1000)
            page.evaluate(PROBE)
            presses(page, 5, False, args.gap_ms)  # warm-up, not counted
            idle = presses(page, args.presses, False, args.gap_ms)
            t1 = time.perf_counter()
            page.locator("#export").click()
            page.wait_for_function("document.querySelector('#status').innerText.includes('exported:')",
                                   timeout=300000)
            export_s = time.perf_counter() - t1
            busy = presses(page, args.presses, True, args.gap_ms)
            browser.close()
    finally:
        server.stop()
        shutil.rmtree(work, ignore_errors=True)
    lines = [
        "# Editor benchmark: a frame step, alone and during an export",
        "",
        f"`python bench/bench_editor.py` — {platform.machine()}, {_cores()} cores, chromium headless (software GL); "
        f"input `{args.input}` (2 people, 4 calibrated cameras, 1088x1920 video); {args.presses} presses each, "
        f"{args.gap_ms} ms apart (after 5 not counted). Editor ready after {ready_s:.1f} s; an export alone "
        f"takes {export_s:.1f} s; the presses during one were made over {len(busy['exports'])} exports.",
        "",
        "| when | measured | presses | median ms | p95 ms | max ms | target |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind in ("label", "frame", "round trip"):
        lines.append(_row("nothing else running", kind, idle[kind], ""))
    for kind in ("label", "frame", "round trip"):
        lines.append(_row("during an export", kind, busy[kind], "≤ 200 ms" if kind == "label" else ""))
    lines += ["", "label: keydown → the new frame's label (in the page); frame: keydown → the new frame's image "
              "loaded (in the page); round trip: the driver's key press → the driver sees the label.", ""]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


def _cores() -> int:
    import os

    return len(os.sched_getaffinity(0))


if __name__ == "__main__":
    main()
