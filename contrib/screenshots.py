"""Take the README's pictures of the operator console: ``docs/console-grid.png``,
``docs/console-timeline.png``, ``docs/console-timeline-zoomed.png`` and
``docs/console-log.png``.

Runs ``bbv run`` on the example site (``tours/``, its simulated line) with a database
and a data directory of its own, opens the console in headless Chromium (Debian's
``chromium``), takes one camera by hand from the page (one of its preset buttons) so
the grid shows a manual owner, runs its wiper a few seconds so the log shows a relay
come and go, and saves the pictures. Usage::

    .venv/bin/python contrib/screenshots.py [--out docs]
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from playwright.sync_api import FloatRect, Page, expect, sync_playwright

ROOT = Path(__file__).resolve().parents[1]
BBV = Path(sys.executable).parent / "bbv"
WAIT_MS = 15_000
# The page's own zoom (console.js), then its first wash brought to the left of the view.
ZOOM_ON_WASH = """() => {
  zoomTo(96);
  const scroll = document.getElementById("tl-scroll");
  const wash = [...scroll.querySelectorAll("rect")].find(
    (r) => (r.querySelector("title")?.textContent || "").startsWith("nightly-wash"));
  const box = wash.getBoundingClientRect();
  scroll.scrollLeft += box.left - scroll.getBoundingClientRect().left - 80;
}"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_engine(work: Path, port: int) -> subprocess.Popen[str]:
    """``bbv run`` on the example site; returns once its API answers (its log says so)."""
    proc = subprocess.Popen(
        [
            str(BBV),
            "run",
            "--tours",
            str(ROOT / "tours"),
            "--db",
            f"sqlite:///{work / 'bbv.sqlite'}",
            "--api",
            f"127.0.0.1:{port}",
            "--no-live",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "XDG_DATA_HOME": str(work / "data")},
    )
    up = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if "control API on" in line:
                up.set()

    threading.Thread(target=read, daemon=True).start()
    if not up.wait(30):
        proc.kill()
        raise SystemExit("screenshots: bbv run did not bring its API up within 30 s")
    return proc


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs", help="where the PNGs go")
    args = parser.parse_args()
    chromium = shutil.which("chromium")
    if chromium is None:
        print("screenshots: no chromium on PATH (apt-get install -y chromium)", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        engine = start_engine(Path(tmp), port)
        try:
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(executable_path=chromium)
                page = browser.new_page(viewport={"width": 1680, "height": 1050})
                page.goto(f"http://127.0.0.1:{port}/console/")
                expect(page.locator(".card")).to_have_count(5, timeout=WAIT_MS)
                car_park = page.locator('.card[data-camera="car-park"]')
                car_park.locator('.quick [data-preset="6"]').click()
                expect(car_park.locator(".owner")).to_have_text("manual", timeout=WAIT_MS)
                car_park.locator("input[name=for-wiper]").fill("3s")
                car_park.locator("[data-output=wiper][data-state=on]").click()
                log = page.locator("#log tbody")
                # The wiper's ON, then its OFF, as the stream brings them.
                expect(log).to_contain_text("wiper ON (manual:car-park:), OFF", timeout=WAIT_MS)
                expect(page.locator("#tl-canvas svg")).to_have_count(1, timeout=WAIT_MS)
                expect(page.locator("#log tbody tr").first).to_be_visible(timeout=WAIT_MS)
                grid = args.out / "console-grid.png"
                page.evaluate("window.scrollTo(0, 0)")  # the clicks scrolled; boxes are the page's
                page.screenshot(path=str(grid), full_page=True, clip=_clip(page, "#top", "#grid"))
                timeline = args.out / "console-timeline.png"
                page.locator("#timeline-panel").screenshot(path=str(timeline))
                # Zoomed in on the night's wash cycle: seconds-long washes and wipes.
                page.evaluate(ZOOM_ON_WASH)
                expect(page.locator("#tl-zoom")).to_have_text("96×")
                zoomed = args.out / "console-timeline-zoomed.png"
                page.locator("#timeline-panel").screenshot(path=str(zoomed))
                logs = args.out / "console-log.png"
                page.evaluate("window.scrollTo(0, 0)")
                rows = page.locator("#log tbody tr").count()
                last = f"#log tbody tr:nth-child({min(rows, 14)})"
                page.screenshot(
                    path=str(logs), full_page=True, clip=_clip(page, "#log-panel", last)
                )
                browser.close()
        finally:
            engine.terminate()
            engine.wait(timeout=15)
    print(f"wrote {grid}, {timeline}, {zoomed} and {logs}")
    return 0


def _clip(page: Page, first: str, last: str) -> FloatRect:
    """The page's box from the top of ``first`` to the bottom of ``last``."""
    top = page.locator(first).bounding_box()
    bottom = page.locator(last).bounding_box()
    assert top is not None and bottom is not None
    return {
        "x": 0,
        "y": top["y"],
        "width": page.viewport_size["width"] if page.viewport_size else 1680,
        "height": bottom["y"] + bottom["height"] - top["y"] + 16,
    }


if __name__ == "__main__":
    sys.exit(main())
