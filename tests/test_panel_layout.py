"""The front panel laid out for one laptop screen (issue 21, "Layout").

The pure parts of :mod:`hamlab.panel.page` (the state's text, the pressure bars, the gains
offered) are checked directly. In Debian's chromium at 1366 × 768 (Playwright): the
e-stop, the state and the angle plot lie inside the viewport and the page does not
scroll; the E-STOP's click reaches the panel at once while the plots stream; a run's
traces stay after an e-stop; the Reset clears the latch, and only the next start clears
the traces; on a plant without pressure signals the bars say so. Every wait polls to a
deadline; no test here is rerun on failure.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from _panel_page import VIEWPORT, click, model, open_page, set_model
from hamlab import load_preset
from hamlab.control.registry import make_controller
from hamlab.panel.page import live_gain_fields, pressure_bars, run_time, status_html

RIG = load_preset("thesis")
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
RATE_HZ = 100.0  # the browser shares the two cores with the loop
WATCHDOG_S = 2.0


# -- the page's pure parts ------------------------------------------------------------
def test_the_backstepping_view_lists_only_its_own_live_gains() -> None:
    for plant, expected in (("thesis", {"gain"}), ("twin", {"gain", "position_gain_v_per_m"})):
        fields = live_gain_fields(make_controller("backstepping", RIG, plant))
        assert {f["name"] for f in fields} == expected
        for f in fields:
            assert f["min"] < f["max"] and f["range"]
    adaptive = {f["name"] for f in live_gain_fields(make_controller("adaptive", RIG, "thesis"))}
    assert adaptive == {"k1_per_s", "k2_per_s", "adaptation_gain", "load_torque_bound_n_m"}
    # a law with no live field offers none (its design would need redoing)
    assert live_gain_fields(make_controller("lqi", RIG, "thesis")) == []


def test_the_state_says_tripped_why_latched_and_who_controls_escaped() -> None:
    view = {
        "phase": "tripped",
        "trip": {"message": "e-stop pressed: <script>x</script>"},
        "estop": {"latched": True, "pressed": {"by": "page-me", "unix_s": 0.0}},
        "owner": "script-<b>",
        "timing": {"samples": 12, "lateness_p99_ms": None, "missed_deadlines": 0},
        "run": "panel-20250101T000000",
    }
    text = status_html(view, "page-me")
    assert "data-state='tripped'" in text and "TRIPPED" in text
    assert "&lt;script&gt;" in text and "<script>" not in text  # a trip's text is escaped
    assert "E-STOP LATCHED" in text and "by this page" in text
    assert "read-only" in text and "script-&lt;b&gt;" in text
    assert "lateness p99 —" in text
    idle = status_html({"phase": "idle", "owner": "page-me"}, "page-me")
    assert "data-state='idle'" in idle and "you control the rig" in idle and "LATCHED" not in idle


def test_pressure_bars_against_the_rating_are_nan_safe() -> None:
    bars = pressure_bars(1.0e6, 2.1e6, 2.0e6, 2.3)
    assert bars["line"] == ["biceps", "triceps"]
    assert bars["mpa"] == [1.0, 2.1] and bars["label"] == ["1.00", "2.10"]
    assert bars["colour"][0] != bars["colour"][1]  # above the rating: another colour
    clipped = pressure_bars(9e6, 1.7e6, 2.0e6, 2.3)
    assert clipped["mpa"][0] == 2.3 and clipped["label"][0] == "9.00"  # shown, not drawn off the plot
    for missing in (None, math.nan, math.inf):
        none = pressure_bars(missing, missing, 2.0e6, 2.3)
        assert all(math.isnan(v) for v in none["mpa"]) and none["label"] == ["—", "—"]


def test_run_names_read_as_times() -> None:
    assert run_time("panel-20251225T073410009990") == "12-25 07:34:10"
    assert run_time("my-run") == "my-run"


# -- in chromium, at 1366 x 768 -------------------------------------------------------
no_chromium = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")


def _wait(cond: Any, timeout_s: float, what: str, context: Any = None) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}" + (f" ({context()})" if context else ""))


def _context(page: Any, panel: Any) -> str:
    """What the panel and the page say, for a failed wait."""
    message = model(page, "message", "text")
    return f"panel {panel.state}, error {panel.error!r}, trip {panel.last_trip()}; page says {message!r}"


@pytest.fixture
def browser() -> Iterator[Any]:
    pytest.importorskip("bokeh")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        try:
            yield b
        finally:
            b.close()


def _serve(tmp_path: Path, plant: str) -> Any:
    from hamlab.panel.server import PanelServer
    from hamlab.panel.state import Panel
    from hamlab.rig.runner import RunnerSettings
    from hamlab.rig.simulated import SimulatedRig

    # as ``hamlab panel`` runs it (the loop in its own process), with the runner's and the
    # simulated board's watchdogs lenient: these tests are about the page, and chromium
    # shares the machine's two cores with the loop (a 0.5 s stall at a run's first sample
    # tripped a run here on a loaded machine)
    factory = functools.partial(
        SimulatedRig, RIG, plant=plant, rate_hz=RATE_HZ, watchdog_s=WATCHDOG_S, linger_s=0.0
    )
    calm = RunnerSettings(watchdog_s=WATCHDOG_S, max_missed_in_window=100)
    panel = Panel(factory, tmp_path / "runs", settings=calm, loop="process")
    return PanelServer(panel, "127.0.0.1", 0).start()


@pytest.fixture
def twin(tmp_path: Path) -> Iterator[Any]:
    srv = _serve(tmp_path, "twin")
    try:
        yield srv
    finally:
        srv.stop()
        srv.panel.close()


def _state(page: Any) -> str:
    return str(page.locator("[data-state]").first.get_attribute("data-state"))


def _times(page: Any) -> list[float]:
    return list(
        page.evaluate("() => Array.from(Bokeh.documents[0].get_model_by_name('telemetry').data.time_s)")
    )


def _inside(page: Any, selector: str) -> dict[str, float]:
    """The element's bounding box, asserted inside the viewport."""
    box = page.locator(selector).first.bounding_box()
    assert box is not None, f"{selector}: not rendered"
    w, h = VIEWPORT["width"], VIEWPORT["height"]
    assert box["width"] > 0 and box["height"] > 0, f"{selector}: empty box {box}"
    assert box["x"] >= 0 and box["y"] >= 0, f"{selector}: {box} starts outside the viewport"
    assert box["x"] + box["width"] <= w and box["y"] + box["height"] <= h, f"{selector}: {box} leaves {w}x{h}"
    return dict(box)


@pytest.mark.realtime
@no_chromium
def test_one_screen_traces_kept_after_an_estop_and_reset_clears_the_latch(twin: Any, browser: Any) -> None:
    panel = twin.panel
    page = open_page(browser, twin.url)
    # on one 1366 x 768 screen, without scrolling: the state, the e-stop, the angle plot
    # (and the other plots, the pressure bars and the gains beside them)
    _wait(lambda: page.locator(".hamlab-angle-plot canvas").count() > 0, 30, "the plots to render")
    for selector in (".hamlab-state", ".hamlab-estop", ".hamlab-angle-plot", ".hamlab-error-plot",
                     ".hamlab-command-plot", ".hamlab-pressure-gauge", ".hamlab-reset"):  # fmt: skip
        _inside(page, selector)
    estop_box = _inside(page, "button:text-is('E-STOP')")
    assert estop_box["height"] >= 60 and estop_box["width"] >= 200  # large
    badge = page.locator("[data-state]").first
    assert float(badge.evaluate("e => parseFloat(getComputedStyle(e).fontSize)")) >= 28  # large type
    scroll = page.evaluate(
        "() => [document.documentElement.scrollWidth, document.documentElement.scrollHeight]"
    )
    assert scroll[0] <= VIEWPORT["width"] and scroll[1] <= VIEWPORT["height"], f"the page scrolls: {scroll}"
    # the gains of the law shown only (backstepping on the twin), bounded by their ranges
    gains = page.evaluate(
        "() => Array.from(Bokeh.documents[0].all_models).filter(m => (m.name || '').startsWith('gain-'))"
        ".map(m => [m.name, m.low, m.high])"
    )
    assert sorted(g[0] for g in gains) == ["gain-gain", "gain-position_gain_v_per_m"]
    assert ["gain-gain", 1.0, 200.0] in gains
    assert model(page, "reset", "disabled") is True  # nothing latched

    click(page, "Take control")
    _wait(lambda: panel.owner is not None and panel.owner.startswith("page-"), 10, "control")
    set_model(page, "ref-kind", "value", "sine")
    set_model(page, "frequency", "value", 0.5)
    click(page, "Start")
    _wait(lambda: _state(page) == "running", 60, "the page to show the run", lambda: _context(page, panel))
    _wait(lambda: len(_times(page)) > 100, 30, "a second of plotted points")
    run = panel.run_dir
    assert run is not None

    # E-stop, while the plots stream: the click reaches the panel at once (the page leaves
    # chromium's main thread time for it; the page before this layout, streaming four
    # plots 25 times a second, took 20 s here on a loaded two-core machine)
    t_click = time.monotonic()
    click(page, "E-STOP")
    _wait(lambda: panel.estop_latched, 30, "the e-stop to reach the panel")
    took = time.monotonic() - t_click
    assert took < 5.0, f"the page's E-STOP took {took:.1f} s to reach the panel"
    # the page shows the trip, latched, with the reason beside the Reset
    _wait(lambda: panel.estop_latched and _state(page) == "tripped", 30, "the page to show the trip")
    _wait(lambda: model(page, "reset", "disabled") is False, 10, "the Reset to be offered")
    _wait(lambda: "LATCHED" in model(page, "status", "text"), 10, "the latch shown")
    assert "e-stop" in model(page, "reset-note", "text")
    assert model(page, "start", "disabled") is True
    _wait(lambda: (run / "stop.json").is_file() and not panel.running, 30, "the run to end")
    # the traces stay: a second of telemetry ticks after the run's end, they are all there
    at_end = len(_times(page))
    ticks = twin.hub.ticks
    _wait(lambda: twin.hub.ticks >= ticks + 25, 20, "a second of telemetry after the run")
    kept = _times(page)
    assert len(kept) >= at_end > 100, "the traces emptied after the e-stop"
    # a page opened now shows them too (the session's last window)
    late = open_page(browser, twin.url)
    _wait(lambda: len(_times(late)) > 100, 20, "the ended run's traces on a new page")
    assert _times(late)[-1] == pytest.approx(kept[-1], abs=0.05)
    late.context.close()

    # Reset: the latch clears (recorded), the traces stay until the next start
    click(page, "Reset e-stop")
    _wait(lambda: not panel.estop_latched, 10, "the reset")
    _wait(lambda: _state(page) == "idle", 20, "the page to show the reset")
    _wait(lambda: model(page, "reset", "disabled") is True, 10, "the Reset to be withdrawn")
    _wait(lambda: model(page, "start", "disabled") is False, 10, "Start to be offered again")
    events = [json.loads(x) for x in (panel.out / "panel-events.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events][-2:] == ["estop", "reset"]
    assert events[-1]["client"] == panel.owner
    assert len(_times(page)) >= len(kept)

    # the next start clears them: only the new run's samples, in time order
    click(page, "Start")
    _wait(
        lambda: panel.run_dir not in (None, run) and _state(page) == "running",
        60,
        "the next run",
        lambda: _context(page, panel),
    )
    new_run = panel.run_dir.name

    def _shown() -> tuple[str, int]:
        tags = page.evaluate("() => Bokeh.documents[0].get_model_by_name('telemetry').tags")
        return (tags[0] if tags else "", len(_times(page)))

    _wait(lambda: _shown()[0] == new_run and _shown()[1] > 20, 30, "the next run's points")
    times = _times(page)
    assert times == sorted(times) and times[0] < 2.0, "the last run's traces were kept past the next start"
    click(page, "Stop")
    _wait(lambda: not panel.running, 30, "the run to stop")


@pytest.mark.realtime
@no_chromium
def test_a_plant_without_pressure_signals_shows_empty_bars(tmp_path: Path, browser: Any) -> None:
    srv = _serve(tmp_path, "thesis")
    try:
        panel = srv.panel
        page = open_page(browser, srv.url)
        click(page, "Take control")
        _wait(lambda: panel.owner is not None, 10, "control")
        click(page, "Start")  # the manual reference
        _wait(lambda: len(_times(page)) > 20, 90, "plotted points", lambda: _context(page, panel))
        _wait(lambda: "no line pressure" in model(page, "rod", "text"), 10, "the bars to say why empty")
        assert model(page, "pressure-bars", "data.label") == ["—", "—"]
        assert _state(page) == "running"  # (NaN pressures broke nothing)
        click(page, "Stop")
        _wait(lambda: not panel.running, 30, "the run to stop")
    finally:
        srv.stop()
        srv.panel.close()
