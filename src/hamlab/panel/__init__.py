"""The live front panel in the browser (``hamlab panel``): a small HTTP + WebSocket API
over a :class:`~hamlab.rig.runner.RigSession` run in its own thread, and a page that uses
only that API. :mod:`hamlab.panel.state` needs no web library; the server needs aiohttp
(``pip install 'hamlab[panel]'``)."""

from hamlab.panel.state import Panel, Refused

__all__ = ["Panel", "Refused"]
