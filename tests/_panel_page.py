"""What the browser tests share: the page at the laptop screen the panel is laid out for,
and its Bokeh models read and set from Playwright."""

from __future__ import annotations

import json
from typing import Any

#: The laptop screen the page is laid out for (issue 21).
VIEWPORT = {"width": 1366, "height": 768}


def open_page(browser: Any, url: str) -> Any:
    page = browser.new_context(viewport=VIEWPORT).new_page()
    response = page.goto(url)
    assert response is not None and response.status == 200
    page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=60_000)
    page.wait_for_function("() => Bokeh.documents[0].get_model_by_name('status') !== null", timeout=60_000)
    return page


def model(page: Any, name: str, attr: str) -> Any:
    return page.evaluate(f"() => Bokeh.documents[0].get_model_by_name('{name}').{attr}")


def set_model(page: Any, name: str, attr: str, value: Any) -> None:
    page.evaluate(f"() => {{ Bokeh.documents[0].get_model_by_name('{name}').{attr} = {json.dumps(value)}; }}")


def click(page: Any, label: str) -> None:
    # force: the plots redraw 25 times a second, which a loaded machine can make look "unstable"
    page.get_by_role("button", name=label, exact=True).click(force=True, no_wait_after=True, timeout=20_000)
