"""``hamlab panel``: the live front panel in the browser (see :mod:`hamlab.panel`)."""

from __future__ import annotations

import contextlib
import io
import os
import secrets
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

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


class _Console(io.TextIOBase):
    """A console stream that a closed pipe cannot break (``hamlab panel | tee log`` and a
    Ctrl-C that ends ``tee`` first): after the first failed write the stream's descriptor
    is pointed at the null device, so nothing the panel does later (a trip's message, the
    interpreter's last flush) raises, and a run's record never waits on its console."""

    def __init__(self, stream: TextIO) -> None:
        super().__init__()
        self._stream = stream
        self._broken = False

    def _lost(self) -> None:
        self._broken = True
        with contextlib.suppress(OSError, ValueError, io.UnsupportedOperation):
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self._stream.fileno())
            os.close(null)

    def write(self, text: str) -> int:
        if not self._broken:
            try:
                self._stream.write(text)
                self._stream.flush()
            except (OSError, ValueError):  # BrokenPipeError, or a closed file
                self._lost()
        return len(text)

    def flush(self) -> None:
        if not self._broken:
            try:
                self._stream.flush()
            except (OSError, ValueError):
                self._lost()

    def fileno(self) -> int:
        return self._stream.fileno()

    def isatty(self) -> bool:
        return not self._broken and self._stream.isatty()

    @property
    def encoding(self) -> str:  # type: ignore[override]
        return getattr(self._stream, "encoding", None) or "utf-8"

    def writable(self) -> bool:
        return True


@contextlib.contextmanager
def _robust_console() -> Iterator[None]:
    saved: tuple[Any, Any] = (sys.stdout, sys.stderr)
    sys.stdout, sys.stderr = _Console(sys.stdout), _Console(sys.stderr)
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved


def _say(text: str) -> None:
    print(text, file=sys.stdout, flush=True)


@click.command()
@_BACKEND
@_RIG_FILE
@PRESET_OPTION
@_SIM_PLANT
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to listen on.")
@click.option(
    "--allow-host",
    "allow_hosts",
    multiple=True,
    metavar="NAME",
    help="A host name the panel answers to besides localhost, 127.0.0.1, ::1 and --host "
    "(repeatable). Requests naming any other host are refused (DNS rebinding).",
)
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
@click.option(
    "--protocols",
    "protocols_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    metavar="DIR",
    help="A folder of protocol files (*.toml) the panel offers by name, besides the shipped "
    "ones; the panel never reads a protocol from a path a request names.",
)
def panel(
    backend: str,
    rig_file: str,
    preset: str,
    plant: str,
    host: str,
    allow_hosts: tuple[str, ...],
    port: int,
    rate: float | None,
    watchdog_ms: float | None,
    max_missed: int,
    loop: str,
    realtime: bool,
    out: Path,
    protocols_dir: Path | None,
) -> None:
    """Serve the live front panel: choose a reference and a controller, tune its gains live,
    Start, Stop, E-stop (Space or Escape), and watch the signals.

    Bound beyond localhost, every API call needs the random token in the printed URL;
    requests naming another host than the bound ones (and --allow-host's) are refused. An
    e-stop latches: no run starts until the client in control resets it (the page, POST
    /api/reset or `hamlab panel-reset`). Ctrl-C stops any run safely and exits. Each run's
    loop runs in its own process (``--loop process``): if the panel's process dies, the
    loop trips to the safe state at once.
    """
    with _robust_console():
        _serve(backend, rig_file, preset, plant, host, allow_hosts, port, rate, watchdog_ms,
               max_missed, loop, realtime, out, protocols_dir)  # fmt: skip


def _serve(
    backend: str,
    rig_file: str,
    preset: str,
    plant: str,
    host: str,
    allow_hosts: tuple[str, ...],
    port: int,
    rate: float | None,
    watchdog_ms: float | None,
    max_missed: int,
    loop: str,
    realtime: bool,
    out: Path,
    protocols_dir: Path | None,
) -> None:
    from hamlab.panel.guard import HostAllowList
    from hamlab.panel.server import PanelServer, require_bokeh
    from hamlab.panel.state import Panel

    require_bokeh()  # the install hint before anything else
    HostAllowList(host, allow_hosts)  # a bad --allow-host fails here, in one line
    factory = RigFactory.from_command(
        backend,
        rig_file,
        preset,
        plant,
        rate_hz=rate,
        watchdog_s=None if watchdog_ms is None else watchdog_ms / 1e3,
    )
    factory()  # a bad --backend fails here, in one line
    settings = runner_settings(watchdog_ms, max_missed, realtime)
    token = None if host in LOCAL_HOSTS else secrets.token_urlsafe(24)
    the_panel = Panel(
        factory,
        out,
        settings=settings,
        start_document={"backend_option": backend, "argv": sys.argv},
        loop=loop,
        protocols=protocols_dir,
    )
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        server = PanelServer(the_panel, host, port, token, allow_hosts=allow_hosts)
        try:
            server.start()
            _say(f"hamlab panel ({backend}, {the_panel.plant_kind}) at {server.url}")
            if token:
                _say(f"  token (needed on every API call): {token}")
            _say("  Ctrl-C to stop")
            while True:
                the_panel.tend()  # the next run's process is spawned here, Ctrl-C kept from it
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
    finally:
        the_panel.close()
        signal.signal(signal.SIGTERM, previous)


# -- a running panel from a terminal -----------------------------------------------------
_URL = click.option(
    "--url",
    default="http://127.0.0.1:8050/",
    show_default=True,
    help="The panel's address, as `hamlab panel` printed it (a ?token= in it is used).",
)
_TOKEN = click.option(
    "--token",
    envvar="HAMLAB_PANEL_TOKEN",
    default=None,
    help="The panel's token, when it is bound beyond localhost [env: HAMLAB_PANEL_TOKEN].",
)
_AS = click.option(
    "--as",
    "client",
    default=None,
    metavar="CLIENT",
    help="The client id to act as [default: cli-USER@HOST]; only the client in control may "
    "reset (a page shows its own id in the panel's events).",
)


def _client_id(client: str | None) -> str:
    import getpass
    import socket

    if client:
        return client
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "user"
    return f"cli-{user}@{socket.gethostname()}"


def _call_panel(url: str, token: str | None, client: str, route: str) -> dict[str, Any]:
    """POST ``route`` on the panel at ``url``; its JSON answer, or a one-line click error
    naming the panel's own reason (a refusal) or why it could not be reached."""
    import json
    import urllib.error
    import urllib.parse
    import urllib.request

    parts = urllib.parse.urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise click.BadParameter(
            f"{url!r}: expected the panel's address, e.g. http://127.0.0.1:8050/", param_hint="--url"
        )
    given = urllib.parse.parse_qs(parts.query).get("token", [None])[0]
    headers = {"X-Hamlab-Client": client, "Content-Type": "application/json"}
    if token or given:
        headers["X-Hamlab-Token"] = str(token or given)
    target = urllib.parse.urlunsplit((parts.scheme, parts.netloc, route, "", ""))
    request = urllib.request.Request(target, data=b"{}", headers=headers, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=10.0) as reply:
            answer: dict[str, Any] = json.loads(reply.read() or b"{}")
            return answer
    except urllib.error.HTTPError as exc:
        try:
            why = json.loads(exc.read()).get("error", "")
        except (ValueError, AttributeError):
            why = ""
        raise click.ClickException(f"{target}: the panel refused ({exc.code}): {why or exc.reason}") from None
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", exc)
        raise click.ClickException(f"{target}: no panel answered ({reason})") from None


@click.command("panel-estop")
@_URL
@_TOKEN
@_AS
def panel_estop(url: str, token: str | None, client: str | None) -> None:
    """E-stop a running panel's rig from a terminal (any client may): it answers once the
    loop has latched the trip. The e-stop stays latched until `hamlab panel-reset`."""
    answer = _call_panel(url, token, _client_id(client), "/api/estop")
    click.echo(f"e-stop: {answer.get('state', 'sent')}")


@click.command("panel-reset")
@_URL
@_TOKEN
@_AS
def panel_reset(url: str, token: str | None, client: str | None) -> None:
    """Reset a running panel's latched e-stop from a terminal, as the client in control
    (it takes control if nobody holds it); recorded in the panel's events."""
    who = _client_id(client)
    answer = _call_panel(url, token, who, "/api/reset")
    what = answer.get("trip") or "e-stop"
    click.echo(f"reset by {who}: {what}; the panel is {answer.get('state', 'idle')}")
