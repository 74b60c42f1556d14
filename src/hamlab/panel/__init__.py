"""The live front panel in the browser (``hamlab panel``): a Bokeh server whose page and
JSON API drive a :class:`~hamlab.rig.runner.RigSession` run in its own process (or a
thread: :mod:`hamlab.rig.isolated`).
:mod:`hamlab.panel.state` needs no web library; the server needs Bokeh
(``pip install 'hamlab[panel]'``)."""

from hamlab.panel.state import Panel, Refused

__all__ = ["Panel", "Refused"]
