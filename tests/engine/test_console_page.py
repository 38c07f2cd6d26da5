"""The console page in a real browser (headless Chromium through Playwright), against
``bbv run`` driving ``bbv simulate`` over a pty.

What the page did is read from the simulated receivers' own trace (the frames that
reached the line) and from the page itself; every wait is on an event: a line of the
trace, or a locator Playwright watches, each with a deadline.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from .test_processes import Child, Sim, free_port, spawn, walk_routines, write_site

pytestmark = pytest.mark.slow

pytest.importorskip("playwright", reason="playwright is not installed (pip install -e '.[dev]')")

from playwright.sync_api import Browser, Locator, Page, expect, sync_playwright  # noqa: E402

CHROMIUM = shutil.which("chromium")
TOKEN = "harbour-desk-7f3a"
MOVE_LEFT = "move left pan-speed=0x20 tilt-speed=0x20"
WAIT_MS = 10_000


def start_engine(tmp_path: Path, port: str, token: str | None = None) -> tuple[Child, str]:
    """``bbv run`` walking ``gate`` on the line at ``port`` with its API up (with
    ``token``, every request needs it): the engine and the console's address."""
    folder = write_site(tmp_path / "site", port, walk_routines())
    api = free_port()
    env = {"XDG_DATA_HOME": str(tmp_path / "data")}
    if token:
        env["BBV_API_TOKEN"] = token
    args = ["run", "--tours", str(folder), "--db", f"sqlite:///{tmp_path / 'bbv.sqlite'}"]
    args += ["--no-live", "--poll", "1s", "--api", f"127.0.0.1:{api}"]
    engine = spawn(args, env=env)
    engine.wait_line(lambda line: "control API on" in line, 15)
    return engine, f"http://127.0.0.1:{api}/console/"


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    if CHROMIUM is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install -y chromium)")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM)
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def line() -> Iterator[Sim]:
    sim = Sim()
    yield sim
    sim.child.stop()


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory, line: Sim) -> Iterator[str]:
    engine, url = start_engine(tmp_path_factory.mktemp("open"), line.url)
    yield url
    engine.stop()


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    context = browser.new_context(viewport={"width": 1600, "height": 1000})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    yield page
    context.close()
    assert errors == [], f"the page's script failed: {errors}"


def card(page: Page, camera: str) -> Locator:
    return page.locator(f'.card[data-camera="{camera}"]')


def test_the_page_shows_the_cameras_live(console: str, page: Page) -> None:
    page.goto(console)
    expect(page.locator("#site")).to_have_text("proc-site", timeout=WAIT_MS)
    expect(page.locator(".card .name")).to_have_text(["gate", "quay"])
    expect(card(page, "gate").locator(".owner")).to_have_text("tour")
    expect(card(page, "gate").locator(".run")).to_have_text("walk")
    expect(card(page, "quay").locator(".owner")).to_have_text("idle")
    # The status comes over the event stream, not from polling.
    expect(page.locator("#conn")).to_have_text("live", timeout=WAIT_MS)
    # The walk goes on in the grid as it goes on on the line.
    expect(card(page, "gate").locator(".last")).to_contain_text("goto", timeout=WAIT_MS)
    expect(page.locator('#buses tr[data-bus="main"]')).to_contain_text("open")
    expect(page.locator("#tl-canvas svg #now")).to_have_count(1, timeout=WAIT_MS)
    expect(page.locator("#tl-labels")).to_contain_text("gate")
    # The log has the runs too: the walk started on gate and runs on.
    expect(page.locator("#log tbody")).to_contain_text("tour walk running", timeout=WAIT_MS)


def test_the_timeline_zooms_and_shows_another_day(console: str, page: Page) -> None:
    page.goto(console)
    plot = page.locator("#tl-canvas svg")
    expect(plot).to_have_count(1, timeout=WAIT_MS)
    whole = float(plot.get_attribute("width") or "0")
    page.locator("#tl-zoom-in").click()
    page.locator("#tl-zoom-in").click()
    expect(page.locator("#tl-zoom")).to_have_text("4×")
    assert float(plot.get_attribute("width") or "0") == pytest.approx(4 * whole)
    # The labels stay put beside the rows that zoom.
    assert page.locator("#tl-labels svg").bounding_box() is not None
    page.locator("#tl-scroll").hover()
    page.mouse.wheel(0, -100)
    expect(page.locator("#tl-zoom")).to_have_text("8×")
    page.locator("#tl-now").click()
    now = page.locator("#tl-canvas #now line")
    scroll = page.locator("#tl-scroll").bounding_box()
    line = now.bounding_box()
    assert scroll is not None and line is not None
    assert scroll["x"] <= line["x"] <= scroll["x"] + scroll["width"], "now is in view"
    page.locator("#tl-fit").click()
    expect(page.locator("#tl-zoom")).to_have_text("1×")
    # Another day: its picture, no now line; today again: the now line is back.
    page.locator("#tl-day").fill("2026-01-05")
    expect(page.locator("#tl-canvas")).to_contain_text("Mon 05 Jan 2026", timeout=WAIT_MS)
    expect(page.locator("#tl-canvas #now")).to_have_count(0)
    page.locator("#tl-today").click()
    expect(page.locator("#tl-canvas #now")).to_have_count(1, timeout=WAIT_MS)


def test_without_the_event_stream_the_page_polls_the_status(
    console: str, page: Page, line: Sim
) -> None:
    # A proxy in the way that does not pass Server-Sent Events through.
    page.route("**/live", lambda route: route.fulfill(status=502, body="bad gateway"))
    page.goto(console)
    expect(page.locator("#conn")).to_have_text("polling", timeout=WAIT_MS)
    expect(page.locator(".card .name")).to_have_text(["gate", "quay"])
    # The walk's steps still show as they reach the line: the goto on gate's card
    # changes from one poll to the next.
    last = card(page, "gate").locator(".last")
    expect(last).to_contain_text("goto", timeout=WAIT_MS)
    first = last.inner_text().split(" · ")[0]
    other = "goto 3" if first == "goto 2" else "goto 2"
    expect(last).to_contain_text(other, timeout=WAIT_MS)
    # The log is polled too: a command given elsewhere shows within a poll.
    page.evaluate(
        """() => fetch('/hold', {method: 'POST', headers: {'Content-Type':
        'application/json'}, body: JSON.stringify({camera: 'quay', actor: 'desk two'})})"""
    )
    expect(page.locator("#log tbody")).to_contain_text("by desk two", timeout=WAIT_MS)


def test_a_goto_clicked_in_the_page_reaches_the_receiver(
    console: str, page: Page, line: Sim
) -> None:
    page.goto(console)
    quay = card(page, "quay")
    quay.locator("input[name=preset]").fill("7")
    sent = time.monotonic()
    quay.get_by_role("button", name="goto", exact=True).click()
    line.wait_command(2, "goto 7", 5, after=sent)
    expect(quay.locator(".msg")).to_contain_text("quay: goto 7 sent", timeout=WAIT_MS)
    expect(quay.locator(".owner")).to_have_text("manual", timeout=WAIT_MS)
    # The audit log in the page shows who sent it.
    expect(page.locator("#log tbody")).to_contain_text("goto 7 by console", timeout=WAIT_MS)


def test_the_log_shows_commands_and_relays_as_recorded_from_the_stream(
    console: str, page: Page
) -> None:
    page.goto(console)
    expect(page.locator("#conn")).to_have_text("live", timeout=WAIT_MS)
    log = page.locator("#log tbody")
    expect(log.locator("tr")).not_to_have_count(0, timeout=WAIT_MS)
    # From here the page reads no log: what it shows next came over the stream.
    read: list[str] = []
    page.on("request", lambda request: read.append(request.url) if "/log" in request.url else None)
    quay = card(page, "quay")
    quay.locator("input[name=preset]").fill("5")
    quay.get_by_role("button", name="goto", exact=True).click()
    expect(log.locator("tr").first).to_contain_text("goto 5 by console", timeout=WAIT_MS)
    quay.locator("input[name=for-wiper]").fill("2s")
    quay.locator("[data-output=wiper][data-state=on]").click()
    wiper = log.locator("tr", has_text="wiper ON (manual:quay:)")
    expect(wiper).to_contain_text("still ON", timeout=WAIT_MS)
    # Its OFF closes the same row rather than adding one.
    expect(wiper).to_contain_text("(off)", timeout=WAIT_MS)
    expect(wiper).to_have_count(1)
    assert read == [], f"the page read the log: {read}"
    # The journal filter applies to what the stream brings too.
    page.locator("#log-kind").select_option("relay")
    expect(log).not_to_contain_text("by console", timeout=WAIT_MS)
    quay.get_by_role("button", name="hold", exact=True).click()
    expect(quay.locator(".msg")).to_contain_text("held", timeout=WAIT_MS)
    quay.locator("input[name=for-wiper]").fill("1s")
    quay.locator("[data-output=wiper][data-state=on]").click()
    # The stream is in order: the hold's entry came before this ON, and was left out.
    expect(log.locator("tr", has_text="wiper ON (manual:quay:)")).to_have_count(2, timeout=WAIT_MS)
    expect(log).not_to_contain_text("by console")


def test_the_presets_a_cameras_tours_use_are_buttons(console: str, page: Page) -> None:
    page.goto(console)
    gate = card(page, "gate")
    # home and wash, then the walk's 2 and 3; quay runs nothing: home only.
    expect(gate.locator(".quick button")).to_have_text(
        ["home 1", "wash 20", "2", "3"], timeout=WAIT_MS
    )
    expect(card(page, "quay").locator(".quick button")).to_have_text(["home 1"])
    gate.locator('.quick [data-preset="3"]').click()
    expect(gate.locator(".msg")).to_contain_text("gate: goto 3 sent", timeout=WAIT_MS)
    expect(gate.locator(".owner")).to_have_text("manual", timeout=WAIT_MS)
    gate.get_by_role("button", name="release", exact=True).click()
    expect(gate.locator(".owner")).to_have_text("tour", timeout=WAIT_MS)


def test_a_move_pressed_and_released_ends_in_a_stop_on_the_line(
    console: str, page: Page, line: Sim
) -> None:
    page.goto(console)
    left = card(page, "quay").get_by_role("button", name="move left", exact=True)
    left.hover()
    pressed = time.monotonic()
    page.mouse.down()
    moved = line.wait_command(2, MOVE_LEFT, 5, after=pressed)
    page.mouse.up()
    stopped = line.wait_command(2, "stop", 5, after=moved)
    # Released at once: the stop came from the release, not from the move's 20 s bound.
    assert stopped - moved < 5


@pytest.mark.parametrize(
    "lose",
    [
        # The pointer slides off the button before it is let go.
        lambda page: page.mouse.move(5, 5),
        # The operator alt-tabs away holding the button: the pointerup never comes.
        lambda page: page.evaluate("window.dispatchEvent(new Event('blur'))"),
        # The tab goes to the background (another tab, the screen locks).
        lambda page: page.evaluate("document.dispatchEvent(new Event('visibilitychange'))"),
    ],
    ids=["pointer-leaves", "window-blurs", "tab-hidden"],
)
def test_a_move_whose_release_is_lost_still_ends_in_a_stop(
    console: str, page: Page, line: Sim, lose: Callable[[Page], object]
) -> None:
    page.goto(console)
    up = card(page, "quay").get_by_role("button", name="move up", exact=True)
    up.hover()
    pressed = time.monotonic()
    page.mouse.down()
    moved = line.wait_command(2, "move up pan-speed=0x20 tilt-speed=0x20", 5, after=pressed)
    lose(page)
    stopped = line.wait_command(2, "stop", 5, after=moved)
    assert stopped - moved < 5  # not the move's own 20 s bound
    page.mouse.up()


def test_a_refused_command_shows_its_error(console: str, page: Page) -> None:
    page.goto(console)
    gate = card(page, "gate")
    expect(gate.locator(".outputs")).to_contain_text("limit 10s", timeout=WAIT_MS)
    gate.locator("input[name=for-wash]").fill("30s")
    gate.locator("[data-output=wash][data-state=on]").click()
    expect(gate.locator(".msg.error")).to_have_text(
        "gate: wash on for 30s refused: the site's wash limit is 10s (ask for --for 10s or less)",
        timeout=WAIT_MS,
    )


def test_without_the_token_the_page_drives_nothing_and_after_login_it_does(
    tmp_path: Path, page: Page
) -> None:
    line = Sim()  # a line of its own: the other tests' engine holds theirs
    engine, url = start_engine(tmp_path, line.url, token=TOKEN)
    try:
        page.goto(url)
        login = page.locator("dialog#login")
        expect(login).to_be_visible(timeout=WAIT_MS)
        expect(page.locator(".card")).to_have_count(0)
        expect(page.locator(".drive")).to_have_count(1)  # only the pause form, hidden
        expect(page.locator(".drive")).to_be_hidden()
        # The page's own origin without the cookie is refused too.
        refused = page.evaluate(
            """() => fetch('/control', {method: 'POST', headers: {'Content-Type':
            'application/json'}, body: JSON.stringify({camera: 'quay', command: 'goto 9'})})
            .then(r => r.status)"""
        )
        assert refused == 401
        login.locator("input[name=token]").fill("not-the-token")
        login.get_by_role("button", name="log in").click()
        expect(page.locator("#login-msg")).to_have_text("wrong token", timeout=WAIT_MS)
        expect(page.locator(".card")).to_have_count(0)

        login.locator("input[name=token]").fill(TOKEN)
        login.get_by_role("button", name="log in").click()
        expect(login).to_be_hidden(timeout=WAIT_MS)
        quay = card(page, "quay")
        quay.locator("input[name=preset]").fill("9")
        sent = time.monotonic()
        quay.get_by_role("button", name="goto", exact=True).click()
        line.wait_command(2, "goto 9", 5, after=sent)
        expect(quay.locator(".msg")).to_contain_text("goto 9 sent", timeout=WAIT_MS)

        page.get_by_role("button", name="log out").click()
        expect(login).to_be_visible(timeout=WAIT_MS)
        expect(page.locator(".card")).to_have_count(0)
    finally:
        engine.stop()
        line.child.stop()
