"""The front panel in a real browser: Debian's chromium driven by Playwright.

The page is a Bokeh document; the tests click its buttons as an operator would and set
its inputs through BokehJS's models (the same change a typed value makes), then read the
page's own data sources and the run directory.
"""

from __future__ import annotations

import functools
import json
import shutil
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

pytest.importorskip("bokeh")
sync_api = pytest.importorskip("playwright.sync_api")

from _panel_page import click, model, open_page, set_model  # noqa: E402
from hamlab import load_preset  # noqa: E402
from hamlab.panel.server import PanelServer  # noqa: E402
from hamlab.panel.state import Panel  # noqa: E402
from hamlab.rig.runner import RunnerSettings  # noqa: E402
from hamlab.rig.simulated import SimulatedRig  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
pytestmark = [
    pytest.mark.realtime,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed"),
]
RIG = load_preset("thesis")
RATE_HZ = 100.0  # the browser shares the two cores with the loop
CALM = RunnerSettings(watchdog_s=0.5, max_missed_in_window=100)


def _wait(cond: Any, timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def browser() -> Iterator[Any]:
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        try:
            yield b
        finally:
            b.close()


def _serve(tmp_path: Path, host: str = "127.0.0.1", token: str | None = None) -> PanelServer:
    # the loop in its own process, as ``hamlab panel`` runs it
    factory = functools.partial(
        SimulatedRig, RIG, plant="twin", rate_hz=RATE_HZ, watchdog_s=0.5, linger_s=0.0
    )
    panel = Panel(factory, tmp_path / "runs", settings=CALM, loop="process")
    return PanelServer(panel, host, 0, token=token).start()


@pytest.fixture
def server(tmp_path: Path) -> Iterator[PanelServer]:
    srv = _serve(tmp_path)
    try:
        yield srv
    finally:
        srv.stop()
        srv.panel.close()


def _points(page: Any) -> int:
    return int(model(page, "telemetry", "data.time_s.length"))


def _state(page: Any) -> str:
    return str(page.locator("[data-state]").first.get_attribute("data-state"))


def test_run_gain_estop_and_the_run_list_from_the_page(server: PanelServer, browser: Any) -> None:
    panel = server.panel
    page = open_page(browser, server.url)
    click(page, "Take control")
    _wait(lambda: panel.owner is not None and panel.owner.startswith("page-"), 10, "control")
    set_model(page, "ref-kind", "value", "sine")
    set_model(page, "amplitude", "value", 10.0)
    set_model(page, "frequency", "value", 0.5)
    click(page, "Start")
    _wait(lambda: _state(page) == "running", 30, "the page to show the run")
    # the plotted data advance
    _wait(lambda: _points(page) > 20, 30, "plotted points")
    first = _points(page)
    _wait(lambda: _points(page) > first + 20, 30, "the plot to advance")
    assert panel.reference_spec["kind"] == "sine" and panel.reference_spec["frequency_hz"] == 0.5
    # a gain, changed on the page, takes effect (and is logged)
    set_model(page, "gain-gain", "value", 12.5)
    click(page, "Apply gains")
    _wait(lambda: panel.controller.settings.gain == 12.5, 10, "the new gain")
    run_dir = panel.run_dir
    assert run_dir is not None
    # E-stop: the loop trips (what the panel's server reads from the loop's process), the
    # page shows it, and the command is at the safe value within one period of the trip.
    # The two waits are apart: in one clean CI run the page showed a latched trip only
    # after more than 10 s (chromium on a loaded 2-core machine; cause not located).
    click(page, "E-STOP")
    _wait(lambda: panel.session is not None and panel.session.tripped, 10, "the loop to trip")
    _wait(lambda: _state(page) == "tripped", 30, "the page to show the trip")
    _wait(lambda: (run_dir / "stop.json").is_file(), 20, "the run to end")
    assert panel.session is not None and panel.session.last_command == 0.0
    events = [json.loads(x) for x in (run_dir / "events.jsonl").read_text().splitlines()]
    # the loop's process took the new gain (what its controller held, recorded there)
    assert any(e["event"] == "param-change" and e["applied"] == {"gain": 12.5} for e in events)
    trip = next(e for e in events if e["event"] == "trip")
    assert trip["code"] == 22  # TRIP_ESTOP
    frame = pd.read_csv(run_dir / "signals.csv")
    after = frame[frame["time_s"] > trip["t_s"] + 1.0 / RATE_HZ + 1e-9]
    assert len(after) <= 1 and (after["input_applied_v"] == 0.0).all()
    assert frame["input_applied_v"].iloc[-1] == 0.0
    # a reloaded page lists the run
    page.reload()
    page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=60_000)
    _wait(lambda: run_dir.name in (model(page, "runs", "data.name") or []), 20, "the run in the list")


def test_a_second_browser_cannot_control_while_the_first_does(server: PanelServer, browser: Any) -> None:
    first = open_page(browser, server.url)
    click(first, "Take control")
    _wait(lambda: server.panel.owner is not None, 10, "the first to take control")
    second = open_page(browser, server.url)
    _wait(lambda: "read-only" in model(second, "status", "text"), 20, "the second page to be read-only")
    assert model(second, "start", "disabled") is True
    assert model(second, "take-control", "disabled") is True
    assert model(second, "estop", "disabled") is False  # anyone may make the rig safe
    assert server.panel.owner is not None and server.panel.owner.startswith("page-")
    owner = server.panel.owner
    # the first releases: the second may take control
    click(first, "Release control")
    _wait(lambda: model(second, "start", "disabled") is False, 20, "the second page to be enabled")
    click(second, "Take control")
    _wait(lambda: server.panel.owner not in (None, owner), 10, "the second to take control")


def _status_of(url: str, headers: dict[str, str] | None = None) -> int:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return int(r.status)
    except urllib.error.HTTPError as e:
        e.close()
        return int(e.code)


def test_beyond_localhost_the_token_guards_page_api_and_sockets(tmp_path: Path, browser: Any) -> None:
    srv = _serve(tmp_path, host="127.0.0.2", token="s3cret-token")
    try:
        base = f"http://127.0.0.2:{srv.port}"
        assert srv.url == f"{base}/?token=s3cret-token"
        # without the token: no page, no API, no sockets
        assert _status_of(base + "/") in (401, 403)
        assert _status_of(base + "/api/state") == 401
        req = urllib.request.Request(base + "/api/estop", method="POST", data=b"{}",
                                     headers={"Content-Type": "application/json"})  # fmt: skip
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(req, timeout=10)
        assert refused.value.code == 401
        refused.value.close()
        upgrade = {"Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
                   "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="}  # fmt: skip
        assert _status_of(base + "/api/ws?client=x", upgrade) == 401
        # Bokeh's own socket: refused without the cookie (401/403), and without a session token
        # that only a page load (which needs the token) hands out (400)
        assert _status_of(base + "/ws", upgrade) in (400, 401, 403)
        # with it: the page loads, and its own calls (cookie) work
        page = open_page(browser, srv.url)
        click(page, "Take control")
        _wait(lambda: srv.panel.owner is not None, 10, "control with the token")
        assert _status_of(base + "/api/state", {"X-Hamlab-Token": "s3cret-token"}) == 200
    finally:
        srv.stop()
        srv.panel.close()


def test_a_closed_tab_that_controls_stops_the_run_safely(server: PanelServer, browser: Any) -> None:
    panel = server.panel
    page = open_page(browser, server.url)
    click(page, "Take control")
    _wait(lambda: panel.owner is not None, 10, "control")
    click(page, "Start")
    _wait(lambda: panel.running and panel.timing()["samples"] > 50, 30, "the run")
    run_dir = panel.run_dir
    assert run_dir is not None
    page.context.close()  # the operator closes the tab: its Bokeh session ends
    _wait(lambda: not panel.running, 15, "the unattended run to stop")
    assert panel.session is not None and panel.session.last_command == 0.0
    assert panel.state == "tripped" and "controlling client was gone" in panel.last_trip()["detail"]  # type: ignore[index]
    events = [json.loads(x) for x in (run_dir / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "controller-gone" for e in events)
    assert pd.read_csv(run_dir / "signals.csv")["input_applied_v"].iloc[-1] == 0.0
