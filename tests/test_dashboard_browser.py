"""The operator dashboard, in a real browser against a real gateway and the soft-PLC.

Chromium runs headless, driven by Playwright for Python with its executable path set to
``$CHROMIUM`` (which `tests/run`, the README's test command, finds or installs: Debian's
chromium, or a browser Playwright installed itself), else Debian's /usr/bin/chromium.
Playwright's own browser download cannot work on an offline machine and is never needed.
The gateway is the real thing: `crane-sim` in its own process (DemoRig), the
GatewayService's cycle in its thread, and the app served by uvicorn (ApiServer) on an
ephemeral loopback port.

The first tests check the dashboard's routes without a browser (fast, and they say what is
wrong more precisely); the browser tests then check what an operator sees and does: the
plain words of the main view and the engineer's quantities behind a remembered toggle, the
event list with the times of a fault and its reset, the history plotted on open (from the
gateway's ring, then live with no gap or duplicate), times of day on the plots, and every
live value greyed with "no data since" while the control cycle is frozen.
"""

from __future__ import annotations

import asyncio
import contextlib
import fnmatch
import os
import signal
import threading
import time
import tomllib
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import httpx
import pytest
import tomlkit

from gateway.api.app import create_app
from gateway.api.dashboard.routes import FILES, STATIC
from gateway.api.server import ApiServer
from gateway.codes import FAULT_TEXT, FaultCode, GatewayState
from gateway.demo.runner import DemoRig
from tests.api_support import TOKEN
from tests.browser_support import CHROMIUM, CHROMIUM_FLAGS, require_chromium
from tests.hil_support import recover, wait_until

pytestmark = [pytest.mark.hil, pytest.mark.browser]

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "artifacts"
VIEWPORT = {"width": 1280, "height": 1500}
# The browser's zone is neither the machine's (UTC) nor the gateway's: the page must show
# times of day in the zone of the person reading it, from the gateway's clock.
TIMEZONE = "Asia/Kolkata"  # UTC+05:30: a wrong offset cannot pass by a whole-hour accident
ZONE = ZoneInfo(TIMEZONE)
# Chromium's start-up and software rendering share this machine's two cores with the
# soft-PLC and the gateway, and other work may run beside the tests: the PLC's heartbeat
# has been seen unchanged for over 200 ms then, the PLC silent for over 100 ms (link lost),
# and the gateway's heartbeat unchanged past the soft-PLC's 200 ms watchdog (which the
# gateway reports as the trolley's drive fault); each (rightly) latches a fault. That
# supervision is tested elsewhere; here it is relaxed so that a busy machine does not fail
# a test about the page. Everything else keeps the lab rig's settings.
PLC_HEARTBEAT_TIMEOUT_S = 1.0
LINK_LOSS_S = 1.0


def relax_supervision(profile: Path) -> None:
    """The link's and both heartbeats' limits in ``profile`` relaxed (see above)."""
    document = tomlkit.parse(profile.read_text(encoding="utf-8"))
    control = document["control"]
    control["plc_heartbeat_timeout_s"] = PLC_HEARTBEAT_TIMEOUT_S  # type: ignore[index]
    control["link_loss_s"] = LINK_LOSS_S  # type: ignore[index]
    control["plc_watchdog_s"] = 2 * LINK_LOSS_S  # type: ignore[index]
    document["simulator"]["plc"]["watchdog_s"] = 2 * LINK_LOSS_S  # type: ignore[index]
    profile.write_text(tomlkit.dumps(document), encoding="utf-8")


# -- the routes, without a browser ----------------------------------------------------------


class Api:
    """The rig's app under uvicorn in a thread, on 127.0.0.1; stopped and started again on
    the same port, it is a gateway whose API went away and came back (same cycle, ring)."""

    def __init__(self, rig: DemoRig, workdir: Path) -> None:
        self.rig = rig
        self.workdir = workdir
        self.port = 0
        self.url = ""
        self._server: ApiServer | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        app = create_app(self.rig.service, TOKEN, self.workdir)
        self._server = server = ApiServer(app, "127.0.0.1", self.port)
        self._thread = threading.Thread(target=asyncio.run, args=(server.serve(),), daemon=True)
        self._thread.start()
        wait_until(lambda: server.server.started, 10, "uvicorn to serve")
        self.port, self.url = server.port, server.url

    def stop(self) -> None:
        if self._server is not None and self._thread is not None:
            self._server.request_exit()
            self._thread.join(10)


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Api]:
    """Soft-PLC process + gateway service + the app under uvicorn on 127.0.0.1:0."""
    workdir = tmp_path_factory.mktemp("dashboard")
    rig = DemoRig("modbus", workdir)
    relax_supervision(rig.profile)  # the service is built from it as the rig is entered
    with rig:
        served = Api(rig, workdir)
        served.start()
        try:
            wait_until(lambda: idle(rig), 15, "the gateway to connect and be idle")
            yield served
        finally:
            served.stop()


@pytest.fixture(scope="module")
def served(api: Api) -> tuple[DemoRig, str]:
    return api.rig, api.url


def idle(rig: DemoRig) -> bool:
    return rig.service.snapshot().supervisor.state is GatewayState.IDLE


def at_rest_without_fault(rig: DemoRig) -> None:
    """Idle, or back to idle through a reset if a stall latched a fault meanwhile."""
    if not idle(rig):
        status = rig.service.snapshot().supervisor
        print(f"before the move: {status.state.name} {status.fault_text!r}, resetting")
        recover(rig)


def test_page_and_assets_are_served_with_a_strict_policy(served: tuple[DemoRig, str]) -> None:
    _rig, url = served
    with httpx.Client(base_url=url, timeout=5) as client:
        page = client.get("/")
        assert page.status_code == 200
        assert page.headers["content-type"].startswith("text/html")
        csp = page.headers["content-security-policy"]
        assert "default-src 'self'" in csp and "connect-src 'self'" in csp
        assert "unsafe-inline" not in csp and "unsafe-eval" not in csp
        for name in ("main.js", "vendor/uplot/uPlot.esm.js", "vendor/uplot/uPlot.min.css"):
            asset = client.get(f"/dashboard/{name}")
            assert asset.status_code == 200, name
            assert asset.headers["x-content-type-options"] == "nosniff"
        assert (
            client.get("/dashboard/main.js").headers["content-type"].startswith("text/javascript")
        )
        # Only the listed files: no path the client makes up reaches anything else.
        for name in ("../routes.py", "..%2Froutes.py", "nope.js", "static/index.html"):
            assert client.get(f"/dashboard/{name}").status_code == 404, name
        assert client.get("/api/v1/health").status_code == 200  # the API is unchanged


def test_codes_come_from_the_gateways_enums(served: tuple[DemoRig, str]) -> None:
    _rig, url = served
    codes = httpx.get(f"{url}/dashboard/codes.json", timeout=5).json()
    assert codes["states"] == {str(int(s)): s.name for s in GatewayState}
    assert codes["faults"] == {str(int(c)): text for c, text in FAULT_TEXT.items()}
    assert codes["payload_refusals"] == [FaultCode.PAYLOAD_UNKNOWN, FaultCode.PAYLOAD_NO_TABLE]


def test_the_vendored_chart_library_ships_with_its_license() -> None:
    names = set(FILES)
    assert {"index.html", "main.js", "vendor/uplot/uPlot.esm.js", "vendor/uplot/LICENSE"} <= names
    assert "MIT License" in (STATIC / "vendor/uplot/LICENSE").read_text(encoding="utf-8")
    # No page or module may reach beyond the gateway (plants are offline).
    for name, path in FILES.items():
        if path.suffix in (".html", ".js", ".css") and not name.startswith("vendor/"):
            text = path.read_text(encoding="utf-8")
            assert "http://" not in text and "https://" not in text, name


def test_every_dashboard_file_ships_in_the_wheel() -> None:
    """pyproject's package-data must match each file the route serves (or the wheel 404s)."""
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    patterns = pyproject["tool"]["setuptools"]["package-data"]["gateway.api.dashboard"]
    for name in FILES:
        assert any(fnmatch.fnmatch(f"static/{name}", p) for p in patterns), name


# -- the browser ----------------------------------------------------------------------------


class BrowserLog:
    """Everything the page said or asked for, to fail on errors and foreign requests."""

    def __init__(self, origin: str) -> None:
        self.origin = origin
        self.console: list[str] = []
        self.errors: list[str] = []
        self.foreign: list[str] = []
        self.urls: list[str] = []
        self.opened_seq = 0  # the gateway's next sample when the page was asked for
        self.opened_at = 0.0  # time.monotonic() then

    def on_console(self, message) -> None:  # playwright ConsoleMessage
        line = f"{message.type}: {message.text}"
        self.console.append(line)
        if message.type == "error":
            self.errors.append(line)

    def on_page_error(self, error) -> None:
        self.errors.append(f"page error: {error}")

    def on_request(self, request) -> None:
        self.urls.append(request.url)
        if not request.url.startswith((self.origin + "/", "data:")):
            self.foreign.append(request.url)

    def expect(self, error: str) -> None:
        """Console errors so far that contain ``error`` were expected: drop them."""
        self.errors = [line for line in self.errors if error not in line]

    def check(self) -> None:
        assert not self.errors, "console errors:\n" + "\n".join(self.errors)
        assert not self.foreign, f"requests beyond the gateway: {self.foreign}"


@pytest.fixture
def page(served: tuple[DemoRig, str], tmp_path: Path):
    """A fresh headless Chromium (fresh profile) on the dashboard, with its log attached."""
    require_chromium()
    from playwright.sync_api import sync_playwright

    rig, url = served
    log = BrowserLog(url)
    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            tmp_path / "chromium-profile",
            executable_path=str(CHROMIUM),
            headless=True,
            args=CHROMIUM_FLAGS,
            viewport=VIEWPORT,
            timezone_id=TIMEZONE,
        )
        try:
            page = context.pages[0] if context.pages else context.new_page()
            page.set_default_timeout(15_000)
            page.on("console", log.on_console)
            page.on("pageerror", log.on_page_error)
            page.on("request", log.on_request)
            log.opened_seq = rig.service.telemetry.next_seq()
            log.opened_at = time.monotonic()
            # Not waiting for "load" here: on a busy machine that alone has taken over 15 s;
            # each test waits for what it needs the page to show, with its own timeout.
            page.goto(url + "/", wait_until="commit")
            yield page, log
        finally:
            context.close()


def until(page, log: BrowserLog, condition: str, timeout_s: float = 15) -> None:
    """Wait for a JS condition on the page; on a timeout, say what the page showed.

    Written as a function (``() => ...``), which Playwright runs through the DevTools
    protocol: a bare expression would go through eval, which the page's CSP forbids.
    """
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:
        page.wait_for_function(f"() => {condition}", timeout=timeout_s * 1000)
    except PlaywrightTimeout:
        shown = page.inner_text("header") + "\n" + page.inner_text("#status-panel")
        raise AssertionError(
            f"not within {timeout_s} s: {condition}\n-- page shows:\n{shown}\n"
            "-- console:\n" + "\n".join(log.console[-30:])
        ) from None


def number(page, selector: str) -> float:
    text = page.inner_text(selector).strip()
    return float(text) if text not in ("", "—") else float("nan")


def text_of(selector: str) -> str:
    """A JS expression: the element's text (shown or not: the engineer view may be off)."""
    return f"document.querySelector('{selector}').textContent"


def time_of_day(unix_s: float) -> str:
    """What the page shows for a time on the gateway's clock, in the browser's zone."""
    return datetime.fromtimestamp(unix_s, ZONE).strftime("%H:%M:%S")


def gateway_unix(rig: DemoRig, sample_t: float) -> float:
    """A sample time on the gateway's wall clock, as GET telemetry's epoch_unix gives it."""
    return time.time() - (time.monotonic() - rig.service.epoch) + sample_t


def expected_fields(status: dict) -> dict[str, str]:
    """The status lines for the fields a gateway may or may not report yet ("—" if not)."""
    ref = status.get("speed_reference")
    bypass = status.get("bypass")
    if "positioning" not in status:
        target = "—"
    elif status["positioning"]:
        target = f"going to {status['target_position_m']:.3f} m"
    else:
        target = "none (buttons move the trolley)"
    return {
        "#st-speedref": "—" if ref is None else f"{round(ref * 100)} % of full speed",
        "#st-bypass": "—" if bypass is None else "BYPASSED" if bypass else "on",
        "#st-target": target,
    }


def watch_headline(page) -> None:
    """Record every headline the page shows (a stop lasts a second or so, polls are 0.5 s)."""
    page.evaluate(
        """() => {
            window.seenHeadlines = [];
            const element = document.querySelector('#st-state');
            new MutationObserver(() => window.seenHeadlines.push(element.textContent))
                .observe(element, { childList: true, characterData: true, subtree: true });
        }"""
    )


def test_dashboard_shows_a_move_and_its_buttons_stop_and_reset(
    served: tuple[DemoRig, str], page
) -> None:
    rig, url = served
    page, log = page
    started = time.monotonic()

    # Loaded: the stream feeds the plots, the state poll the status panel, config the ERL.
    until(page, log, "Number(document.querySelector('#plot-velocity').dataset.samples) > 20")
    page.wait_for_selector("#plot-erl canvas", state="attached")
    # the soft-PLC publishes the swing angles (shown in the engineer view)
    page.wait_for_selector("#plot-swing canvas", state="attached")
    until(page, log, f"{text_of('#erl-now')}.includes('(in use)')")
    at_rest_without_fault(rig)
    until(page, log, "document.querySelector('#st-state').dataset.state === 'IDLE'")
    until(page, log, f"{text_of('#st-fault')} === 'none'")
    until(page, log, f"{text_of('#st-link-detail')}.startsWith('modbus connected')")

    # A one-axis crane: no axis titles, no bridge block or plots (tests/test_dashboard_axes_
    # browser.py shows them on a two-axis crane).
    for two_axis_only in ("#trolley-title", "#bridge-status", "#bridge-plots"):
        assert page.is_hidden(two_axis_only), two_axis_only
    for further_axes in ("#axes-status", "#axes-plots"):
        assert page.eval_on_selector(further_axes, "e => e.childElementCount") == 0
    # The main view speaks plainly and hides the engineer's quantities.
    assert page.inner_text("#st-state") == "Ready, at rest"
    assert page.inner_text("#st-link") == "connected"
    assert page.inner_text("#st-payload") == "0 · paper DMP"
    status = httpx.get(f"{url}/api/v1/state", timeout=5).json()["supervisor"]
    for selector, shown in expected_fields(status).items():
        assert page.inner_text(selector).startswith(shown), (selector, status)
    for hidden in ("#st-method", "#st-lateness", "#profile-panel", "#swing"):
        assert not page.is_visible(hidden), hidden
    log.check()

    # A start the gateway refuses, in the operator's words.
    at_rest_without_fault(rig)
    rig.sim.operate("remote_disable")
    rig.sim.operate("press_forward")
    try:
        until(page, log, f"{text_of('#st-state')} === 'Start refused: remote enable off'")
    finally:
        rig.sim.operate("release_forward")
        rig.sim.operate("remote_enable")
    until(page, log, f"{text_of('#st-state')} === 'Ready, at rest'")

    # Before a login, Stop is refused by the page itself: nothing is sent.
    assert page.inner_text("#session-status").startswith("Not logged in")
    page.click("#btn-stop")
    until(page, log, f"{text_of('#cmd-result')} === 'Log in first.'")
    # Log in once: the token is sent in the login's body and kept nowhere; the session's
    # cookie is HttpOnly (no script sees it), and the CSRF token lives in the page's memory.
    page.fill("#token-input", TOKEN)
    page.click("#btn-login")
    until(page, log, f"{text_of('#session-who')} === 'Logged in as admin (engineer)'")
    assert page.is_hidden("#login-form") and page.input_value("#token-input") == ""
    assert page.evaluate("document.cookie") == ""
    stored = "() => JSON.stringify([{...sessionStorage}, {...localStorage}])"
    assert TOKEN not in page.evaluate(stored) and TOKEN not in page.content()
    cookies = page.context.cookies()
    assert [(c["name"], c["httpOnly"], c["sameSite"]) for c in cookies] == [
        ("crane_session", True, "Strict")
    ]

    # A move: the operator presses forward on the soft-PLC; the velocity plot follows.
    assert abs(number(page, "#now-setpoint")) < 1e-9
    before = int(page.get_attribute("#plot-velocity", "data-samples") or 0)
    at_rest_without_fault(rig)
    until(page, log, "document.querySelector('#st-state').dataset.state === 'IDLE'")
    watch_headline(page)
    rig.sim.operate("press_forward")
    try:
        until(page, log, "Number(document.querySelector('#now-setpoint').textContent) > 0.05")
        until(page, log, "document.querySelector('#st-state').dataset.state === 'CRUISING'")
        assert page.inner_text("#st-state") == "Moving forward"
        assert number(page, "#now-speed") > 0.05
        after = int(page.get_attribute("#plot-velocity", "data-samples") or 0)
        assert after > before, (before, after)

        # Stop from the page: a software stop, shaped, to rest.
        seq = rig.service.telemetry.next_seq()
        page.click("#btn-stop")
        until(page, log, f"{text_of('#cmd-result')}.startsWith('stop accepted')")
        wait_until(lambda: idle(rig), 20, "the gateway to be idle after the stop")
        wait_until(
            lambda: rig.sim.state()["inputs"]["trolley_speed_mps"] == 0.0, 10, "trolley at rest"
        )
        until(page, log, "document.querySelector('#st-state').dataset.state === 'IDLE'")
    finally:
        rig.sim.operate("release_forward")

    seen = page.evaluate("window.seenHeadlines")
    assert "Moving forward — speeding up" in seen and "Stopping" in seen, seen
    states = [GatewayState(s.state) for s in rig.service.telemetry.since(seq, 100_000)]
    first_stop = states.index(GatewayState.STOPPING)
    assert set(states[first_stop:]) == {GatewayState.STOPPING, GatewayState.IDLE}, states
    assert states[-1] is GatewayState.IDLE
    # The held button did not start it again: after a stop a move needs a fresh press.
    assert rig.service.telemetry.latest(1)[0].setpoint_mps == 0.0

    stop_posts = [u for u in log.urls if u.endswith("/api/v1/stop")]
    assert len(stop_posts) == 1 and all(TOKEN not in u for u in log.urls)
    # The page holds no token, so its Stop went with the session, accepted by a gateway that
    # refuses a session's POST without its CSRF header and this page's Origin.
    until(page, log, "Number(document.querySelector('#now-speed').textContent) === 0")

    # A drive fault latches; once its cause is gone, Fault reset from the page clears it
    # (the gateway pulses the PLC's fault-reset bit, which acknowledges the drive).
    fault_at = time.time()
    rig.sim.operate("drive_fault")
    until(page, log, "document.querySelector('#st-state').dataset.state === 'FAULT'")
    assert page.inner_text("#st-state") == "Fault: drive fault — reset needed"
    assert page.inner_text("#st-fault") == f"{int(FaultCode.DRIVE_FAULT)}: drive fault"
    present = r"/^4: drive fault \(trolley\), for \d+ s$/"
    until(page, log, f"{present}.test({text_of('#st-present')})")
    rig.sim.operate("drive_fault_clear")
    page.click("#btn-reset")
    # "reset…" shows while the request is under way; wait for the answer itself
    until(page, log, f"/^reset (?!…)/.test({text_of('#cmd-result')})")
    assert page.inner_text("#cmd-result").startswith("reset accepted"), page.inner_text(
        "#cmd-result"
    )
    until(page, log, "document.querySelector('#st-state').dataset.state === 'IDLE'")
    until(page, log, f"{text_of('#st-fault')} === 'none'")
    # Settle beside them, with the same session: at rest and ready, the gateway takes it.
    page.click("#btn-settle")
    until(page, log, f"/^settle (?!…)/.test({text_of('#cmd-result')})")
    assert page.inner_text("#cmd-result") == "settle accepted (state was IDLE)"

    # The event list shows the fault and its reset, with their times on the gateway's
    # clock in the browser's zone, and their severity in words (not by colour alone).
    events = httpx.get(f"{url}/api/v1/events", timeout=5).json()["events"]
    fault = next(
        e
        for e in events
        if e["kind"] == "fault" and "drive fault" in e["text"] and e["time"] >= fault_at - 1
    )
    reset = next(e for e in events if e["kind"] == "reset" and e["seq"] > fault["seq"])
    assert fault["severity"] == "alarm"
    for event in (fault, reset):
        row = f"#events-body tr[data-seq='{event['seq']}']"
        until(page, log, f'document.querySelector("{row}") !== null')
        cells = page.locator(f"{row} td").all_inner_texts()
        severity = {"alarm": "Alarm", "warning": "Warning", "info": "Info"}[event["severity"]]
        assert cells[0] == time_of_day(event["time"]), (cells, event)
        assert cells[1].endswith(severity) and cells[2] == event["kind"], cells
        assert cells[3] == event["text"] and cells[4] == (event["who"] or "—"), cells
    assert reset["who"] == "admin"  # the page's reset, by the session of the token "admin"
    newest_first = page.eval_on_selector_all(
        "#events-body tr", "rows => rows.map(r => Number(r.dataset.seq))"
    )
    assert newest_first == sorted(newest_first, reverse=True), newest_first
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=ARTIFACTS / "dashboard.png", full_page=True)

    # A reload keeps the session (the cookie), and Log out ends it on the gateway too.
    page.reload(wait_until="commit")
    who = "document.querySelector('#session-who')?.textContent"  # null until parsed
    until(page, log, f"{who} === 'Logged in as admin (engineer)'")
    page.click("#btn-logout")
    until(page, log, f"{text_of('#session-status')}.startsWith('Logged out.')")
    assert page.is_visible("#login-form")
    session = page.evaluate("() => fetch('api/v1/session').then(r => r.json())")
    assert session == {"session": None}
    log.check()
    # 9 s measured at a load average of 8 on 2 cores, 21 s at 12, 52 s at 16.
    assert time.monotonic() - started < 90


def plotted(page) -> dict[str, int]:
    """What the velocity plot holds: samples, first and last seq, holes, restarts, and the
    backfill (samples from GET telemetry on open) and the seq the live stream began at."""
    data = page.eval_on_selector("#plot-velocity", "e => ({ ...e.dataset })")
    return {key: int(value) for key, value in data.items() if value != ""}


def seconds_of_day(clock: str) -> float:
    hours, minutes, seconds = clock.split(":")
    return int(hours) * 3600 + int(minutes) * 60 + float(seconds)


def test_dashboard_backfills_on_open_plots_times_of_day_and_greys_when_the_stream_stops(
    api: Api, page
) -> None:
    rig = api.rig
    page, log = page
    started = time.monotonic()

    # On open: the ring's history first (samples from before the page was asked for),
    # then the live stream from the next one on, with neither a hole nor a duplicate.
    until(page, log, "Number(document.querySelector('#plot-velocity').dataset.backfill) > 0")
    load_s = time.monotonic() - log.opened_at
    backfill_bytes = page.evaluate(
        """() => performance.getEntriesByType('resource')
            .filter(e => e.name.includes('/api/v1/telemetry?limit='))
            .map(e => e.encodedBodySize)[0]"""
    )
    first = plotted(page)
    print(
        f"page open to history plotted: {load_s:.2f} s; backfill {first['backfill']} samples, "
        f"{backfill_bytes} bytes"
    )
    assert first["firstSeq"] <= log.opened_seq - 100, (first, log.opened_seq)  # >= 2 s back
    assert first["liveFrom"] - first["firstSeq"] == first["backfill"], first
    until(
        page,
        log,
        f"Number(document.querySelector('#plot-velocity').dataset.lastSeq) > "
        f"{first['liveFrom'] + 25}",
    )
    held = plotted(page)
    assert held["gaps"] == 0 and held["restarts"] == 0, held
    assert held["samples"] == held["lastSeq"] - held["firstSeq"] + 1, held  # each seq once

    # The time axis reads as a clock in the browser's zone: the cursor near the right edge
    # shows a time of day within the last minute.
    box = page.locator("#plot-velocity .u-over").bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + box["width"] * 0.98, box["y"] + box["height"] / 2)
    cursor = page.inner_text("#plot-velocity .u-legend .u-series:first-child .u-value")
    now = datetime.now(ZONE)
    behind = (now.hour * 3600 + now.minute * 60 + now.second - seconds_of_day(cursor)) % 86400
    assert behind < 5, (cursor, now.isoformat())

    # The cycle process frozen (SIGSTOP: it neither dies nor sends): within a couple of
    # seconds every live value is greyed and the page says since when nothing came.
    pid = rig.service.snapshot().process.pid
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)
    try:
        frozen_at = time.monotonic()
        until(page, log, "document.body.dataset.stale === 'true'", timeout_s=4)
        greyed_after = time.monotonic() - frozen_at
        last = rig.service.telemetry.latest(1)[0]
        banner = page.inner_text("#stale-banner")
        grey = page.evaluate(
            """() => ['#status-panel .facts', '#st-state', '#plots-panel']
                .map(s => getComputedStyle(document.querySelector(s)).filter)"""
        )
    finally:
        # Thawed in time (the host replaces a cycle silent for 5 s), unless a loaded machine
        # made the page that slow: then the process is gone, and its successor runs.
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)
    print(f"greyed {greyed_after:.2f} s after the cycle froze")
    # A second either side: the page and this test compute the gateway's epoch separately.
    shown_since = {time_of_day(gateway_unix(rig, last.t) + d) for d in (-1, 0, 1)}
    assert any(f"No data since {clock}:" in banner for clock in shown_since), banner
    assert "control cycle sends nothing" in banner, banner
    assert all("grayscale(1)" in f for f in grey), grey

    # Thawed: live again, the samples of the freeze's end came through the same stream.
    until(page, log, "document.body.dataset.stale === undefined")
    assert page.is_hidden("#stale-banner")
    after_freeze = plotted(page)
    assert after_freeze["gaps"] == 0 and after_freeze["restarts"] == 0, after_freeze
    recover(rig)  # the freeze outlasted the link-loss time: a fault may have latched

    # The gateway's API gone (the page's link to it lost) while its cycle runs on: greyed,
    # "does not answer"; back on the same port, the break is filled from the ring, so the
    # plot holds every sample once, and the stream goes on after them.
    api.stop()
    try:
        until(page, log, "document.body.dataset.stale === 'true'", timeout_s=5)
        lost_banner = page.inner_text("#stale-banner")
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=ARTIFACTS / "dashboard-stale.png", full_page=True)
    finally:
        api.start()
    assert "the gateway does not answer" in lost_banner, lost_banner
    until(page, log, "document.body.dataset.stale === undefined", timeout_s=10)
    # (the plot's data attributes follow at its next redraw, within 0.1 s)
    fetches = "Number(document.querySelector('#plot-velocity').dataset.fetches)"
    until(page, log, f"{fetches} > {after_freeze['fetches']}")
    back = plotted(page)
    assert back["gaps"] == 0 and back["restarts"] == 0, back
    assert back["samples"] == back["lastSeq"] - back["firstSeq"] + 1, back
    print(f"telemetry GETs (1 on open, 1 per break or skip): {back['fetches']}")
    log.expect("ERR_CONNECTION_REFUSED")  # what the browser said while the API was away

    # The engineer view: the quantities behind the words, remembered across a reload,
    # whose own backfill plots what this page had already shown.
    page.click("#btn-view")
    assert page.get_attribute("#btn-view", "aria-pressed") == "true"
    for shown in ("#st-method", "#st-lateness", "#st-state-code", "#profile-panel", "#swing"):
        assert page.is_visible(shown), shown
    assert "l_v" in page.inner_text("#erl-now") and "t_α" in page.inner_text("#erl-now")
    assert "ms now" in page.inner_text("#st-lateness")
    assert "θ2" in page.inner_text("#swing")
    seen_before_reload = plotted(page)["lastSeq"]
    page.reload()
    until(page, log, "Number(document.querySelector('#plot-velocity').dataset.backfill) > 0")
    assert page.get_attribute("body", "data-view") == "engineer"
    assert page.is_visible("#plot-swing canvas")
    assert plotted(page)["firstSeq"] < seen_before_reload - 100
    page.screenshot(path=ARTIFACTS / "dashboard-engineer.png", full_page=True)
    log.check()
    # 6 s measured at a load average of 8 on 2 cores, 60 s at 12.
    assert time.monotonic() - started < 90


def test_the_payload_shown_follows_the_hook_and_an_unknown_one_is_refused(
    served: tuple[DemoRig, str], page
) -> None:
    """The soft-PLC's rigger hangs the short beam (its operator API): the page shows what
    the gateway now plans for and that payload's tables. Then the gateway's profile loses
    the beam's recipe while the beam still hangs there, and a press is refused with 16."""
    rig, _url = served
    page, log = page
    started = time.monotonic()
    at_rest_without_fault(rig)
    shows = "document.querySelector('{}').textContent"  # shown or not (engineer view)
    until(page, log, f"{shows.format('#st-payload')} === '0 · paper DMP'")
    until(page, log, f"{shows.format('#erl-now')}.includes('payload 0 · paper DMP: erl (in use)')")

    beam = rig.service.profile.payload(1)
    assert beam is not None and beam.table("erl") is not None
    rig.sim.change_payload(1)
    until(page, log, f"{shows.format('#st-payload')} === '1 · short beam'")
    l_v = beam.table("erl").lookup(rig.sim.state()["inputs"]["rope_length_m"]).l_v
    erl_now = f"payload 1 · short beam: erl (in use): l_v {l_v:.4f} m"
    until(page, log, f"{shows.format('#erl-now')}.includes('{erl_now}')")
    assert "1 · short beam: l_p 0.30 m, m2 3.00 kg" in page.text_content("#profile-facts")
    assert page.get_attribute("#st-payload", "data-level") == "ok"
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=ARTIFACTS / "dashboard-payload.png", full_page=True)

    recipes = [r.model_dump(mode="json", exclude_none=True) for r in rig.service.profile.payloads]
    rig.service.update_profile({"payloads": []})
    try:
        until(page, log, f"{shows.format('#st-payload')} === '1 · not in this profile'")
        rig.sim.operate("press_forward")
        refused = f"16: {FAULT_TEXT[FaultCode.PAYLOAD_UNKNOWN]} (payload 1)"
        until(page, log, f"{shows.format('#st-refusal')} === '{refused}'")
        assert page.get_attribute("#st-refusal", "data-level") == "bad"
        assert page.get_attribute("#st-state", "data-state") == "IDLE"
        assert page.inner_text("#st-state").startswith("Start refused: selected payload")
        assert "No ERL table to show for payload 1" in page.text_content("#erl-now")
        page.screenshot(path=ARTIFACTS / "dashboard-payload-refused.png", full_page=True)
    finally:
        rig.sim.operate("release_forward")
        rig.service.update_profile({"payloads": recipes})
        rig.sim.change_payload(0)
    at_rest_without_fault(rig)  # a stall may have latched a fault, which keeps the refusal
    until(page, log, f"{shows.format('#st-payload')} === '0 · paper DMP'")
    until(page, log, f"{shows.format('#st-refusal')} === '—'")
    log.check()
    assert time.monotonic() - started < 30


def test_status_lines_read_clearly_where_the_lab_rig_hardly_goes(page) -> None:
    """Through the page's own modules with the served codes: a selection that waits for
    rest (the soft-PLC only swaps loads at rest, so a live rig hardly shows one), a
    refusal 17, which the lab-rig profiles cannot cause (both payloads have tables), and
    the operator's words for a reverse move, a positioning move, a bypass and a reduced
    speed reference, as a gateway with the PLC-side controls reports them."""
    page, log = page
    words = page.evaluate(
        """async () => {
            const w = await import('./dashboard/wording.js');
            const codes = await (await fetch('dashboard/codes.json')).json();
            const still = { direction: 0, refusal: 0, fault: 0 };
            const both = { ...still, refusal: 15, refusal_text: codes.faults[15] };
            const moving = { direction: -1, refusal: 0, fault: 0, speed_reference: 0.5,
                             bypass: true, positioning: false, target_position_m: null };
            const toTarget = { ...moving, direction: 1, bypass: false, speed_reference: 1.0,
                               positioning: true, target_position_m: 2.35 };
            return {
                reverse: w.headline(moving, 'DECELERATING').text,
                target: w.headline(toTarget, 'CRUISING').text,
                disabled: w.headline(still, 'DISABLED').text,
                both: w.headline(both, 'IDLE').text,
                speedref: w.speedReferenceLine(moving, 0.176),
                full: w.speedReferenceLine(toTarget, 0.176).text,
                bypass: w.bypassLine(moving),
                noBypass: w.bypassLine(toTarget).text,
                going: w.targetLine(toTarget).text,
                none: w.targetLine(moving).text,
                absent: [w.speedReferenceLine(still, 0.176), w.bypassLine(still),
                         w.targetLine(still), w.swayLine(undefined)].map(line => line.text),
                swinging: w.swayLine({ known: true, trusted: true, amplitude_deg: 1.23,
                                       uncertainty_deg: 0.2, sensor: false }),
                untrusted: w.swayLine({ known: true, trusted: false, amplitude_deg: 1.23,
                                        uncertainty_deg: 2.5, sensor: false }),
                still: w.swayLine({ known: true, trusted: true, amplitude_deg: 0.001,
                                    uncertainty_deg: 0.0, sensor: false }).text,
            };
        }"""
    )
    assert words["reverse"] == "Moving in reverse — slowing down"
    assert words["target"] == "Moving to the target"
    assert words["disabled"] == "Not ready: remote enable off or e-stop open"
    assert words["both"] == "Stopped: both direction buttons pressed"
    assert words["speedref"] == {"text": "50 % of full speed (0.088 m/s)", "level": "warn"}
    assert words["full"] == "100 % of full speed (0.176 m/s)"
    assert words["bypass"]["text"].startswith("BYPASSED") and words["bypass"]["level"] == "warn"
    assert words["swinging"] == {"text": "load swinging about 1.2 deg", "level": ""}
    assert words["untrusted"] == {"text": "swing estimate not trusted (±2.5 deg)", "level": "warn"}
    assert words["still"] == "load hanging still"
    assert words["noBypass"] == "on"
    assert words["going"] == "going to 2.350 m" and words["none"].startswith("none")
    assert words["absent"] == ["—", "—", "—", "—"]  # a gateway without the PLC-side controls

    shown = page.evaluate(
        """async () => {
            const p = await import('./dashboard/payload.js');
            const codes = await (await fetch('dashboard/codes.json')).json();
            const names = new Map([[0, 'paper DMP'], [2, 'mould']]);
            const status = { payload_id: 0, payload_name: 'paper DMP', payload_requested: 2,
                             refusal: 0, refusal_text: codes.faults[0] };
            const noTable = { payload_id: 2, payload_name: 'mould', payload_requested: 2,
                              refusal: 17, refusal_text: codes.faults[17] };
            return {
                pending: p.describePayload(status, names),
                unnamed: p.describePayload(status, null),
                noTable: p.describeRefusal(noTable, codes.payload_refusals),
                other: p.describeRefusal({ ...noTable, refusal: 13,
                                           refusal_text: codes.faults[13] },
                                         codes.payload_refusals),
            };
        }"""
    )
    assert shown["pending"] == {
        "text": "0 · paper DMP — 2 · mould requested, taken once at rest",
        "level": "warn",
    }
    assert shown["unnamed"]["text"] == "0 · paper DMP — 2 requested, taken once at rest"
    no_table = FAULT_TEXT[FaultCode.PAYLOAD_NO_TABLE]
    assert shown["noTable"] == {"text": f"17: {no_table} (payload 2 · mould)", "level": "bad"}
    assert shown["other"] == {"text": f"13: {FAULT_TEXT[FaultCode.NOT_ENABLED]}", "level": "warn"}
    log.check()


def test_the_plot_window_stays_bounded_in_the_browser(page) -> None:
    """An hour of samples at 50 Hz through the page's own window class: memory stays flat."""
    page, log = page
    kept = page.evaluate(
        """async () => {
            const { SampleWindow } = await import('./dashboard/buffers.js');
            const window = new SampleWindow(['setpoint_mps'], 60, 6000);
            let longest = 0;
            for (let seq = 0; seq < 180000; seq++) {
                window.push({ seq, t: seq * 0.02, setpoint_mps: 0.1 });
                longest = Math.max(longest, window.length);
            }
            const span = window.last('t') - window.t[0];
            window.push({ seq: 5, t: 0.1, setpoint_mps: 0 });  // the gateway restarted
            const afterRestart = window.length;
            window.push({ seq: 9, t: 0.18, setpoint_mps: 0 });  // 6, 7, 8 lost
            return { longest, span, slack: window.slack, afterRestart, gaps: window.gaps,
                     hole: window.columns.setpoint_mps, seqs: window.seq,
                     restarts: window.restarts };
        }"""
    )
    # A hole in the seqs becomes a null row, so the plot breaks its line there.
    assert kept["gaps"] == 3 and kept["hole"] == [0, None, 0] and kept["seqs"] == [5, None, 9]
    assert kept["restarts"] == 1
    # 60 s at 20 ms, plus the batch the trim waits for (at most 5 % of the hard cap).
    assert kept["slack"] <= 300 and kept["longest"] <= 3001 + kept["slack"], kept
    assert 60 - 1e-6 <= kept["span"] <= 60 + 0.02 * kept["slack"], kept
    assert kept["afterRestart"] == 1
    log.check()


def test_an_axis_named_after_the_first_samples_gets_nulls_for_them(page) -> None:
    """GET state may name the crane's further axes after the stream's first samples: their
    columns then start with nulls (a gap in the plot, not a zero), read from `axes`."""
    page, log = page
    kept = page.evaluate(
        """async () => {
            const { SampleWindow, axisKey } = await import('./dashboard/buffers.js');
            const window = new SampleWindow(['setpoint_mps'], 60, 6000);
            const sample = (seq, speed) => ({ seq, t: seq * 0.02, setpoint_mps: 0.1,
                axes: { trolley: { speed_mps: 0.1 }, gantry: { speed_mps: speed } } });
            window.push(sample(0, 0.5));
            window.push(sample(1, 0.6));
            window.addAxis('gantry', ['speed_mps', 'dmp_deg']);
            window.addAxis('gantry', ['speed_mps']);  // named again: nothing changes
            window.push(sample(2, 0.7));
            window.push(sample(4, 0.9));  // 3 lost
            const speed = window.columns[axisKey('gantry', 'speed_mps')];
            const held = { speed: [...speed], dmp: [...window.columns['gantry.dmp_deg']],
                           last: window.last('gantry.speed_mps'),
                           keys: Object.keys(window.columns) };
            window.push(sample(0, 0.2));  // the gateway restarted: the axis stays
            return { ...held, afterRestart: window.columns['gantry.speed_mps'] };
        }"""
    )
    assert kept["keys"] == ["setpoint_mps", "gantry.speed_mps", "gantry.dmp_deg"]
    assert kept["speed"] == [None, None, 0.7, None, 0.9] and kept["last"] == 0.9
    assert kept["dmp"] == [None] * 5  # no such field in the samples: null, not 0
    assert kept["afterRestart"] == [0.2]
    log.check()


def test_further_axes_blocks_follow_the_axis_list(page) -> None:
    """Each further axis gets a copy of each kind's template, with its ids and title, in
    the gateway's order; the copies of an axis the crane no longer has are removed."""
    page, log = page
    shown = page.evaluate(
        """async () => {
            const { AxisBlocks, furtherAxes } = await import('./dashboard/axes.js');
            const status = document.createElement('div');
            const plotted = document.createElement('div');
            const blocks = new AxisBlocks([
                { template: document.getElementById('axis-status-template'), container: status },
                { template: document.getElementById('axis-plots-template'), container: plotted },
            ]);
            const ids = (container) => [...container.children].map((e) => e.id);
            const steps = [];
            for (const axes of [['gantry', 'portal'], ['portal'], ['crab', 'portal']]) {
                const change = blocks.sync(axes);
                steps.push({ ...change, status: ids(status), plotted: ids(plotted) });
            }
            const names = furtherAxes({ axes: { trolley: {}, crab: {}, portal: {} } });
            return {
                steps, names,
                title: status.querySelector('#crab-status h3').textContent,
                state: status.querySelector('#st-crab-state') !== null,
                plot: plotted.querySelector('#plot-crab-velocity').dataset.samples,
                speedTitle: plotted.querySelector('#crab-plots h3').textContent,
                templated: status.querySelectorAll('[data-id]').length,
                unchanged: blocks.sync(['crab', 'portal']),
            };
        }"""
    )
    first, second, third = shown["steps"]
    assert first == {
        "added": ["gantry", "portal"],
        "removed": [],
        "status": ["gantry-status", "portal-status"],
        "plotted": ["gantry-plots", "portal-plots"],
    }
    assert second["removed"] == ["gantry"] and second["status"] == ["portal-status"]
    assert third["added"] == ["crab"] and third["status"] == ["crab-status", "portal-status"]
    assert third["plotted"] == ["crab-plots", "portal-plots"]
    assert shown["names"] == ["crab", "portal"]  # the trolley is the page's own displays
    assert shown["title"] == "Crab" and shown["state"] and shown["plot"] == "0"
    assert shown["speedTitle"].startswith("Crab speed")
    assert shown["templated"] == 0  # every data-id became an id
    assert shown["unchanged"] == {"added": [], "removed": []}
    log.check()
