"""A screenshot of the front panel running a sine on the simulated twin (the README's).

Usage: ``python examples/panel_screenshot.py [OUT.png]`` (needs ``hamlab[panel]``,
Playwright and Debian's chromium). It starts the panel on a free port, opens the page,
takes control, starts a ±10° sine at 0.2 Hz, waits until it runs and 12 s more, and
captures the page at 1366 × 768.
"""

from __future__ import annotations

import base64
import sys
import tempfile
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

from hamlab import load_preset
from hamlab.panel.server import PanelServer
from hamlab.panel.state import Panel
from hamlab.rig.runner import RunnerSettings
from hamlab.rig.simulated import SimulatedRig


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/images/panel.png")
    rig = load_preset("thesis")
    with tempfile.TemporaryDirectory() as d:
        # lenient timing: chromium and Playwright's driver share this machine's cores with the loop
        lenient = RunnerSettings(watchdog_s=0.5, max_missed_in_window=100)
        twin = lambda: SimulatedRig(rig, plant="twin", rate_hz=200.0, watchdog_s=0.5)  # noqa: E731
        panel = Panel(twin, Path(d) / "runs", settings=lenient)
        server = PanelServer(panel, "127.0.0.1", 0).start()
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox"])
                page = browser.new_page(viewport={"width": 1366, "height": 768})  # one laptop screen
                page.goto(server.url)
                page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=60_000)
                page.get_by_role("button", name="Take control", exact=True).click(force=True)
                doc = "Bokeh.documents[0]"
                page.evaluate(f"() => {{ {doc}.get_model_by_name('ref-kind').value = 'sine'; }}")
                page.evaluate(f"() => {{ {doc}.get_model_by_name('frequency').value = 0.2; }}")
                page.get_by_role("button", name="Start", exact=True).click(force=True)
                page.wait_for_selector("[data-state=running]", timeout=60_000)
                time.sleep(12.0)
                # the CDP capture: Playwright's own waits for web fonts a headless chromium lacks
                cdp = page.context.new_cdp_session(page)
                shot = cdp.send("Page.captureScreenshot", {"format": "png"})
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_bytes(base64.b64decode(shot["data"]))
                page.get_by_role("button", name="Stop", exact=True).click(force=True)
                browser.close()
        finally:
            server.stop()
            panel.close()
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
