"""``hamlab panel``: the live front panel in the browser (see :mod:`hamlab.panel`)."""

from __future__ import annotations

import secrets
import signal
import sys
import time
from pathlib import Path

import click

from hamlab.cli._common import PRESET_OPTION
from hamlab.cli.rig import (
    _BACKEND,
    _MAX_MISSED,
    _RATE,
    _RIG_FILE,
    _SIM_PLANT,
    _WATCHDOG,
    RigFactory,
    runner_settings,
)

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


@click.command()
@_BACKEND
@_RIG_FILE
@PRESET_OPTION
@_SIM_PLANT
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to listen on.")
@click.option(
    "--port", type=click.IntRange(0, 65535), default=8050, show_default=True, help="0: any free port."
)
@_RATE
@_WATCHDOG
@_MAX_MISSED
@click.option(
    "--loop",
    type=click.Choice(["process", "thread"]),
    default="process",
    show_default=True,
    help="Run the control loop in its own process (the web server never delays it) or in "
    "a thread of the panel's.",
)
@click.option(
    "--realtime/--no-realtime",
    default=True,
    show_default=True,
    help="Ask for real-time priority (SCHED_FIFO) and locked memory for the loop where the OS "
    "allows (root or CAP_SYS_NICE; the run's events say what it got). A browser on the same "
    "cores otherwise delays the loop's wake-ups.",
)
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    default=Path("runs"),
    show_default=True,
    metavar="DIR",
    help="Where runs are recorded (each in DIR/panel-<UTC time>/) and listed from.",
)
def panel(
    backend: str,
    rig_file: str,
    preset: str,
    plant: str,
    host: str,
    port: int,
    rate: float | None,
    watchdog_ms: float | None,
    max_missed: int,
    loop: str,
    realtime: bool,
    out: Path,
) -> None:
    """Serve the live front panel: choose a reference and a controller, tune its gains live,
    Start, Stop, E-stop (Space or Escape), and watch the signals.

    Bound beyond localhost, every API call needs the random token in the printed URL.
    Ctrl-C stops any run safely and exits. Each run's loop runs in its own process (``--loop
    process``): if the panel's process dies, the loop trips to the safe state at once.
    """
    from hamlab.panel.server import PanelServer, require_bokeh
    from hamlab.panel.state import Panel

    require_bokeh()  # the install hint before anything else
    factory = RigFactory.from_command(backend, rig_file, preset, plant, rate_hz=rate)
    factory()  # a bad --backend fails here, in one line
    settings = runner_settings(watchdog_ms, max_missed, realtime)
    the_panel = Panel(
        factory,
        out,
        settings=settings,
        start_document={"backend_option": backend, "argv": sys.argv},
        loop=loop,
    )
    token = None if host in LOCAL_HOSTS else secrets.token_urlsafe(24)
    server = PanelServer(the_panel, host, port, token)
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        server.start()
        click.echo(f"hamlab panel ({backend}, {the_panel.plant_kind}) at {server.url}")
        if token:
            click.echo(f"  token (needed on every API call): {token}")
        click.echo("  Ctrl-C to stop")
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        the_panel.close()
        signal.signal(signal.SIGTERM, previous)
