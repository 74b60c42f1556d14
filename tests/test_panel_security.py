"""The panel as an attack surface and as an instrument (issue 21): bounded bodies and an
e-stop no other request can delay, the host allow-list (DNS rebinding), protocols by name
only, bounded live gains, a latching e-stop, honest start replies, a console that cannot
break a run's record, and the minor server defects (Bokeh's socket with ``?token=``,
``--host ::1``, the access log, Ctrl-C while the spare loop process imports).

Every server is real, on loopback, over the simulated rig in wall-clock time.
"""

from __future__ import annotations

import asyncio
import functools
import http.client
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

aiohttp = pytest.importorskip("aiohttp")
pytest.importorskip("bokeh")

from hamlab import load_preset  # noqa: E402
from hamlab.control.registry import CONTROLLER_NAMES  # noqa: E402
from hamlab.errors import ConfigError, HardwareError  # noqa: E402
from hamlab.panel.server import PanelServer  # noqa: E402
from hamlab.panel.state import Panel, settings_fields  # noqa: E402
from hamlab.rig.runner import RunnerSettings  # noqa: E402
from hamlab.rig.simulated import SimulatedRig  # noqa: E402

pytestmark = pytest.mark.realtime
RIG = load_preset("thesis")
CALM = RunnerSettings(watchdog_s=0.5, max_missed_in_window=100)
REBIND = "rebind.attacker.example"
#: "A few kB is enough for every endpoint": what the tests send beyond it.
FEW_KB = 8192


def _factory(plant: str = "twin") -> Any:
    return functools.partial(SimulatedRig, RIG, plant=plant, rate_hz=200.0, watchdog_s=0.5, linger_s=0.0)


class _PortThatCannotOpen(SimulatedRig):
    """A rig whose port cannot be opened (what a wrong ``serial:/dev/tty...`` does)."""

    def configure(self) -> None:
        raise HardwareError("serial port /dev/ttyHAMLAB9: cannot open (no such device)")


class _SlowToOpen(SimulatedRig):
    """A rig whose port takes 1.5 s to open (a USB adapter enumerating)."""

    def configure(self) -> None:
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:  # the device's own time, not a test's synchronisation
            time.sleep(0.01)
        super().configure()


def _wait(cond: Any, timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _call(
    port: int,
    method: str,
    path: str,
    body: Any = None,
    *,
    host: str = "127.0.0.1",
    headers: dict[str, str] | None = None,
    raw: bytes | None = None,
    timeout: float = 10.0,
    address: str = "127.0.0.1",
) -> tuple[int, Any]:
    """One request with exactly the headers given (``host``: the Host header's name)."""
    conn = http.client.HTTPConnection(address, port, timeout=timeout)
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    hdrs = {"Host": f"{host}:{port}" if ":" not in host else f"[{host}]:{port}", "X-Hamlab-Client": "op"}
    if data is not None:
        hdrs["Content-Type"] = "application/json"
    hdrs.update(headers or {})
    try:
        conn.request(method, path, body=data, headers=hdrs)
        resp = conn.getresponse()
        payload = resp.read()
    finally:
        conn.close()
    try:
        return resp.status, json.loads(payload)
    except ValueError:
        return resp.status, payload


def _serve(tmp_path: Path, loop: str = "thread", **kw: Any) -> PanelServer:
    factory = kw.pop("factory", _factory())
    extra = {"protocols": kw.pop("protocols")} if "protocols" in kw else {}
    panel = Panel(factory, tmp_path / "runs", settings=CALM, loop=loop, **extra)
    return PanelServer(panel, kw.pop("host", "127.0.0.1"), 0, **kw).start()


@pytest.fixture
def server(tmp_path: Path) -> Iterator[PanelServer]:
    srv = _serve(tmp_path)
    try:
        yield srv
    finally:
        srv.stop()
        srv.panel.close()


def _start(srv: PanelServer, body: Any = None, client: str = "op") -> dict[str, Any]:
    status, reply = _call(
        srv.port,
        "POST",
        "/api/start",
        body or {"reference": {"kind": "manual"}},
        headers={"X-Hamlab-Client": client},
        timeout=60.0,  # a first run in a fresh process may compile its parts first
    )
    assert status == 200, reply
    # sampling: the loop looks at the e-stop's slot from its first read on (an e-stop during
    # the warm-up is answered once the loop reads, which on a loaded machine can be late)
    _wait(
        lambda: srv.panel.session is not None and len(srv.panel.session.rows) > 20, 60.0, "the first samples"
    )
    return reply  # type: ignore[no-any-return]


# -- item 2: bounded bodies; an e-stop nothing delays -----------------------------------------
def _declared(port: int, method: str, path: str, length: int) -> str:
    """The status line answered to headers that declare a body of ``length`` bytes, none
    of which is sent (a server that waits for the body times this out)."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
    try:
        sock.sendall(
            f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {length}\r\n\r\n".encode()
        )
        return sock.recv(4096).decode("latin-1")
    finally:
        sock.close()


def test_a_body_beyond_a_few_kb_is_refused_413_from_its_headers(server: PanelServer) -> None:
    """Every endpoint: 413 for a declared 80 MB body, answered from the headers (the body
    is never read), and for a chunked body once it passes the bound."""
    for path in (
        "/api/params",
        "/api/start",
        "/api/reference",
        "/api/controller",
        "/api/claim",
        "/api/reset",
    ):
        head = _declared(server.port, "POST", path, 80_000_000)
        assert head.startswith("HTTP/1.1 413"), (path, head)
        assert "at most" in head
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10.0)
    try:
        chunks = iter([b"[" + b"1," * 20_000 + b"1]"])
        conn.request("POST", "/api/params", body=chunks, encode_chunked=True,
                     headers={"Content-Type": "application/json", "Transfer-Encoding": "chunked"})  # fmt: skip
        assert conn.getresponse().status == 413
    finally:
        conn.close()
    # Bokeh's own routes read no large body either
    assert _declared(server.port, "POST", "/", 4 * FEW_KB).split()[1] in ("400", "405", "413")
    assert server.panel.controller.settings.gain == 10.0 and server.panel.session is None


def test_deeply_nested_json_is_a_400_not_a_500(server: PanelServer) -> None:
    deep = b"[" * 3000 + b"]" * 3000  # under the size bound, past Python's recursion limit
    status, reply = _call(server.port, "POST", "/api/params", raw=deep)
    assert status == 400 and "nested" in reply["error"], reply
    nested: Any = 1.0
    for _ in range(20):
        nested = [nested]
    status, reply = _call(server.port, "POST", "/api/params", {"changes": {"gain": nested}})
    assert status == 400 and "nested" in reply["error"], reply


def test_the_estop_needs_no_json_and_answers_tripped_once_the_loop_latched(server: PanelServer) -> None:
    _start(server)
    # no Content-Type, a body that is not JSON: still the e-stop (its body is never read)
    status, reply = _call(
        server.port, "POST", "/api/estop", raw=b"\x00 not json", headers={"Content-Type": ""}
    )
    assert status == 200, reply
    session = server.panel.session
    assert session is not None and session.tripped  # latched before the reply was sent
    assert reply["state"] == "tripped" and reply["estop"] is True


def test_the_estop_goes_through_while_another_call_holds_the_panel(server: PanelServer) -> None:
    """A call holding the panel's lock (a slow start, a controller being built) delays every
    other call, but not the e-stop (HTTP and the API's WebSocket)."""
    _start(server)
    panel = server.panel
    with panel._lock:  # what a start configuring a rig does
        status, reply = _call(server.port, "POST", "/api/estop", {}, timeout=5.0)
        assert status == 200 and reply["state"] == "tripped", reply
        assert panel.session is not None and panel.session.tripped


async def _ws_estop(port: int) -> dict[str, Any]:
    origin = f"http://127.0.0.1:{port}"
    async with (
        aiohttp.ClientSession() as http_,
        http_.ws_connect(f"ws://127.0.0.1:{port}/api/ws?client=watcher", headers={"Origin": origin}) as ws,
    ):
        await ws.send_str(json.dumps({"type": "estop"}))
        t_end = asyncio.get_running_loop().time() + 10.0
        while asyncio.get_running_loop().time() < t_end:
            msg = await ws.receive(timeout=10.0)
            data = json.loads(msg.data)
            if data.get("type") == "estop":
                return data  # type: ignore[no-any-return]
    raise AssertionError("no e-stop reply on the socket")


@pytest.mark.parametrize("loop", ["thread", "process"])
def test_the_websocket_estop_message_trips_the_loop(tmp_path: Path, loop: str) -> None:
    srv = _serve(tmp_path, loop=loop)
    try:
        _start(srv)
        reply = asyncio.run(_ws_estop(srv.port))
        assert reply["confirmed"] is True and reply["state"] == "tripped"
        assert srv.panel.session is not None and srv.panel.session.tripped
        _wait(lambda: not srv.panel.running, 10.0, "the run to end")
        assert srv.panel.session.last_command == 0.0
    finally:
        srv.stop()
        srv.panel.close()


# -- item 3: DNS rebinding ------------------------------------------------------------------
def test_a_rebound_host_name_is_refused_on_every_route_and_the_rig_does_not_start(
    server: PanelServer,
) -> None:
    port = server.port
    foreign = {"Origin": f"http://{REBIND}:{port}"}
    status, reply = _call(
        port, "POST", "/api/start", {"reference": {"kind": "manual"}}, host=REBIND, headers=foreign
    )
    assert status == 403 and REBIND in reply["error"], reply
    assert server.panel.session is None and server.panel.state == "idle"
    for method, path in (("GET", "/api/state"), ("GET", "/"), ("POST", "/api/estop")):
        assert _call(port, method, path, host=REBIND, headers=foreign)[0] == 403, path
    upgrade = {"Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
               "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==", **foreign}  # fmt: skip
    for path in ("/api/ws?client=x", "/ws"):
        assert _call(port, "GET", path, host=REBIND, headers=upgrade)[0] == 403, path
    # the names a local panel answers to
    for name in ("127.0.0.1", "localhost", "LOCALHOST"):
        assert _call(port, "GET", "/api/state", host=name)[0] == 200, name
    assert _call(port, "GET", "/", host="localhost")[0] == 200


def test_allow_host_adds_a_name() -> None:
    from hamlab.panel.guard import HostAllowList

    hosts = HostAllowList("127.0.0.1", ["rig.lab"])
    assert hosts.allows("rig.lab:8050") and hosts.allows("[::1]:8050") and hosts.allows("127.0.0.7")
    assert not hosts.allows(f"{REBIND}:8050") and not hosts.allows("") and not hosts.allows("10.0.0.5")
    wide = HostAllowList("0.0.0.0")
    assert wide.allows("10.0.0.5:8050") and not wide.allows("rig.lab:8050")  # an address is not rebound
    with pytest.raises(ConfigError, match="--allow-host"):
        HostAllowList("127.0.0.1", ["evil/path"])


# -- item 4: protocols by name, never paths -------------------------------------------------
def _lab_protocols(tmp_path: Path) -> Path:
    """An operator's folder with one protocol, ``lab-step`` (the shipped step, renamed)."""
    from importlib import resources

    own = tmp_path / "protocols"
    own.mkdir(parents=True)
    step = (resources.files("hamlab.experiments") / "protocols" / "step.toml").read_text("utf-8")
    (own / "lab-step.toml").write_text(step.replace('name = "step"', 'name = "lab-step"'))
    return own


def test_a_protocol_is_never_read_from_a_path_a_request_names(server: PanelServer, tmp_path: Path) -> None:
    """The reply is the same whether the path exists, is TOML, or holds keys; nothing runs."""
    secret = tmp_path / "secret.toml"
    secret.write_text('api_key_of_the_lab = "hunter2"\n')
    lab = _lab_protocols(tmp_path) / "lab-step.toml"
    errors = []
    for name in (str(secret), "/etc/hostname", "/no/such/file.toml", "../../etc/passwd", str(lab)):
        body = {"reference": {"kind": "protocol", "name": name}, "duration_s": 5.0}
        status, reply = _call(server.port, "POST", "/api/start", body, timeout=30.0)
        assert status == 400, reply
        assert "hunter2" not in reply["error"] and "api_key_of_the_lab" not in reply["error"]
        errors.append(re.sub(r"^reference\.name = .*?: ", "", reply["error"]))
    assert len(set(errors)) == 1, errors  # one reply, whatever the path
    assert server.panel.session is None
    assert _start(server, {"reference": {"kind": "protocol", "name": "step"}, "duration_s": 5.0})["run"]


def test_the_operators_protocol_folder_is_offered_by_name(tmp_path: Path) -> None:
    srv = _serve(tmp_path, protocols=_lab_protocols(tmp_path))
    try:
        assert {"lab-step", "step"} <= set(_call(srv.port, "GET", "/api/state")[1]["protocols"])
        reply = _start(srv, {"reference": {"kind": "protocol", "name": "lab-step"}, "duration_s": 5.0})
        assert srv.panel.reference_spec == {"kind": "protocol", "name": "lab-step", "run": "lab-step"}
        assert reply["run"].startswith("panel-")
    finally:
        srv.stop()
        srv.panel.close()
    with pytest.raises(ConfigError, match="shipped protocol"):
        Panel(_factory(), tmp_path / "runs", protocols=_shadowing(tmp_path))


def _shadowing(tmp_path: Path) -> Path:
    folder = tmp_path / "shadow"
    folder.mkdir()
    (folder / "step.toml").write_text((_lab_protocols(tmp_path / "x") / "lab-step.toml").read_text())
    return folder


# -- item 5: bounded live gains ---------------------------------------------------------------
def test_an_absurd_gain_is_refused_naming_field_value_and_range(server: PanelServer) -> None:
    status, reply = _call(server.port, "POST", "/api/params", {"changes": {"gain": 1e308}})
    assert status == 400, reply
    assert reply["error"].startswith("gain = 1e+308") and "(1, 200]" in reply["error"]
    for bad in (200.5, True, "12", None):
        assert _call(server.port, "POST", "/api/params", {"changes": {"gain": bad}})[0] == 400, bad
    status, reply = _call(server.port, "POST", "/api/params", {"changes": {"gain": 200}})
    assert status == 200 and reply["settings"]["gain"] == 200.0
    # a field the panel does not offer live (the rod loop's is; the law's structure is not)
    status, reply = _call(server.port, "POST", "/api/params", {"changes": {"law": "adaptive"}})
    assert status == 400 and "law" in reply["error"]


@pytest.mark.parametrize("plant", ["thesis", "twin"])
def test_every_live_field_is_bounded_and_its_preset_value_inside(tmp_path: Path, plant: str) -> None:
    """Each controller's offered fields are exactly the table's; the preset's value lies in
    each range, its ends are taken by the controller, and 1e308 is refused."""
    from hamlab.panel.live_bounds import LIVE_BOUNDS

    panel = Panel(_factory(plant), tmp_path / "runs", settings=CALM)
    try:
        for name in CONTROLLER_NAMES:
            panel.select_controller("op", name)
            ctrl = panel.controller
            table = LIVE_BOUNDS.get((name, str(ctrl.output_unit)), {})
            editable = {f["name"] for f in settings_fields(ctrl) if f["editable"]}
            assert editable == set(table), (name, editable)
            for field, bound in table.items():
                value = getattr(ctrl.settings, field)
                assert bound.check(field, value) == value, (name, field)
                panel.set_params("op", {field: bound.hi})  # the top of the range is a valid setting
                with pytest.raises(ConfigError, match=re.escape(bound.describe())):
                    panel.set_params("op", {field: 1e308})
                panel.set_params("op", {field: value})
            others = [
                f for f in type(ctrl.settings).model_fields if f not in table and f != "sample_period_s"
            ]
            for field in others[:1]:
                with pytest.raises(ConfigError, match="not a parameter the panel changes"):
                    panel.set_params("op", {field: getattr(ctrl.settings, field)})
    finally:
        panel.close()


# -- item 6: the e-stop latches ---------------------------------------------------------------
def test_an_estop_latches_until_the_controlling_client_resets_it(server: PanelServer) -> None:
    port, panel = server.port, server.panel
    _start(server)
    assert _call(port, "POST", "/api/estop", {}, headers={"X-Hamlab-Client": "watcher"})[0] == 200
    _wait(lambda: not panel.running, 10.0, "the run to end")
    status, reply = _call(port, "POST", "/api/start", {"reference": {"kind": "manual"}})
    assert status == 409 and "latched" in reply["error"] and "/api/reset" in reply["error"], reply
    s = _call(port, "GET", "/api/state")[1]
    assert s["state"] == "tripped" and s["estop"]["latched"] and s["estop"]["pressed"]["by"] == "watcher"
    # only the client in control resets it
    status, reply = _call(port, "POST", "/api/reset", {}, headers={"X-Hamlab-Client": "watcher"})
    assert status == 403, reply
    status, reply = _call(port, "POST", "/api/reset", {})
    assert status == 200 and reply["state"] == "idle" and reply["by"] == "op", reply
    assert _call(port, "POST", "/api/reset", {})[0] == 409  # nothing left to reset
    events_file = panel.out / "panel-events.jsonl"
    _wait(lambda: events_file.is_file() and events_file.read_text().count("\n") >= 2, 5.0, "the record")
    events = [json.loads(x) for x in events_file.read_text().splitlines()]
    assert [e["event"] for e in events] == ["estop", "reset"]
    assert events[0]["client"] == "watcher" and events[1]["client"] == "op" and events[1]["run"]
    # the next run starts, and its start document names the reset it followed
    reply = _start(server)
    config = json.loads((panel.out / reply["run"] / "config.json").read_text())
    assert json.dumps(config).count("estop_reset") == 1
    # an e-stop with no run going latches too; the socket's reset message clears it
    assert _call(port, "POST", "/api/stop", {})[0] == 200
    _wait(lambda: not panel.running, 10.0, "the run to stop")
    assert _call(port, "POST", "/api/estop", {})[1]["state"] == "tripped"
    assert _call(port, "POST", "/api/start", {})[0] == 409
    assert asyncio.run(_ws_reset(port))["type"] == "reset"
    assert panel.state == "idle" and not panel.estop_latched


def test_the_cli_estops_and_resets_a_running_panel_as_the_client_in_control(server: PanelServer) -> None:
    """``hamlab panel-estop`` / ``panel-reset``: the third way to reset (issue 21, item 6)."""
    from click.testing import CliRunner

    from hamlab.cli import cli

    port, panel, url = server.port, server.panel, server.url
    runner = CliRunner()
    _start(server)
    done = runner.invoke(cli, ["panel-estop", "--url", url, "--as", "terminal"])
    assert done.exit_code == 0 and "e-stop: tripped" in done.output, done.output
    _wait(lambda: not panel.running, 10.0, "the run to end")
    # "op" (who started the run) holds control: another client's reset is refused, in one line
    # op is still there: a call keeps its control (unheard of for 2 s, an idle panel frees it)
    assert _call(port, "POST", "/api/claim", {})[0] == 200
    refused = runner.invoke(cli, ["panel-reset", "--url", url, "--as", "terminal"])
    assert refused.exit_code == 1 and "refused (403)" in refused.output and "Traceback" not in refused.output
    assert panel.estop_latched
    done = runner.invoke(cli, ["panel-reset", "--url", url, "--as", "op"])
    assert done.exit_code == 0 and "reset by op" in done.output and "idle" in done.output, done.output
    assert not panel.estop_latched and _call(port, "GET", "/api/state")[1]["state"] == "idle"
    events_file = panel.out / "panel-events.jsonl"
    _wait(lambda: events_file.read_text().count("\n") >= 2, 5.0, "the reset's record")
    events = [json.loads(x) for x in events_file.read_text().splitlines()]
    assert [(e["event"], e["client"]) for e in events] == [("estop", "terminal"), ("reset", "op")]
    again = runner.invoke(cli, ["panel-reset", "--url", url, "--as", "op"])
    assert again.exit_code == 1 and "refused (409)" in again.output and "nothing to reset" in again.output
    # no panel there, and a URL that is not one: one line each
    gone = runner.invoke(cli, ["panel-reset", "--url", "http://127.0.0.1:9/"])
    assert gone.exit_code == 1 and "no panel answered" in gone.output and "Traceback" not in gone.output
    bad = runner.invoke(cli, ["panel-estop", "--url", "panel.local"])
    assert bad.exit_code == 2 and "--url" in bad.output


async def _ws_reset(port: int) -> dict[str, Any]:
    async with (
        aiohttp.ClientSession() as http_,
        http_.ws_connect(
            f"ws://127.0.0.1:{port}/api/ws?client=op", headers={"Origin": f"http://127.0.0.1:{port}"}
        ) as ws,
    ):
        await ws.send_str(json.dumps({"type": "reset"}))
        while True:
            data = json.loads((await ws.receive(timeout=10.0)).data)
            if data.get("type") in ("reset", "error"):
                return data  # type: ignore[no-any-return]


# -- item 7: honest start replies; a record the console cannot break --------------------------
@pytest.mark.parametrize("loop", ["thread", "process"])
def test_start_answers_the_error_of_a_run_that_fails_at_once(tmp_path: Path, loop: str) -> None:
    factory = functools.partial(_PortThatCannotOpen, RIG, plant="twin", rate_hz=200.0)
    srv = _serve(tmp_path, loop=loop, factory=factory)
    try:
        status, reply = _call(srv.port, "POST", "/api/start", {"reference": {"kind": "manual"}}, timeout=30.0)
        assert status == 500 and "run" not in reply, reply
        assert "/dev/ttyHAMLAB9: cannot open" in reply["error"] and "\n" not in reply["error"]
    finally:
        srv.stop()
        srv.panel.close()


def test_start_answers_after_the_first_sample_and_out_must_be_a_folder(
    server: PanelServer, tmp_path: Path
) -> None:
    reply = _start(server)
    assert reply["state"] == "running"
    assert server.panel.session is not None and len(server.panel.session.rows) > 0
    a_file = tmp_path / "not-a-folder"
    a_file.write_text("")
    with pytest.raises(ConfigError, match="not-a-folder: a file, not a folder"):
        Panel(_factory(), a_file, settings=CALM)


def test_a_slow_start_keeps_its_client_in_control(tmp_path: Path) -> None:
    """The panel's lock is not held while a rig opens, but the gone policy (here 0.5 s)
    still counts from the run's first sample: the client keeps control through a slow
    start, and the run it then leaves unattended is stopped (not left with no owner)."""
    factory = functools.partial(_SlowToOpen, RIG, plant="twin", rate_hz=200.0)
    panel = Panel(factory, tmp_path / "runs", settings=CALM, gone_after_s=0.5)
    srv = PanelServer(panel, "127.0.0.1", 0).start()
    try:
        _start(srv)
        _wait(lambda: panel.gone_events == 1, 30.0, "the unattended run to be stopped")
        assert panel.state == "tripped" and "was gone" in str(panel.last_trip())
    finally:
        srv.stop()
        panel.close()


def _panel_cli(tmp_path: Path, *args: str) -> tuple[subprocess.Popen[bytes], int]:
    cmd = [sys.executable, "-m", "hamlab", "panel", "--port", "0", "--rate", "200", "--plant", "twin",
           "--out", str(tmp_path / "runs"), "--watchdog", "500", "--max-missed", "100", *args]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    assert proc.stdout is not None
    line = proc.stdout.readline().decode()
    while line and " at http" not in line:
        line = proc.stdout.readline().decode()
    assert " at http" in line, line
    port = int(line.rsplit(":", 1)[1].split("/")[0])
    return proc, port


def _closed_console_run(tmp_path: Path, loop: str) -> None:
    """``hamlab panel --allow-host rig.lab --protocols DIR | tee log`` whose ``tee`` has gone:
    a run of the folder's protocol, an e-stop (a trip's console line), Ctrl-C; the run's
    record is complete all the same."""
    protocols = str(_lab_protocols(tmp_path))
    proc, port = _panel_cli(tmp_path, "--loop", loop, "--allow-host", "rig.lab", "--protocols", protocols)
    try:
        assert proc.stdout is not None
        proc.stdout.close()  # the console's reader is gone: every later write is EPIPE
        assert _call(port, "GET", "/api/state", host=REBIND)[0] == 403
        body = {"reference": {"kind": "protocol", "name": "lab-step"}, "duration_s": 30.0}
        status, reply = _call(port, "POST", "/api/start", body, host="rig.lab", timeout=30.0)
        assert status == 200, reply
        run_dir = tmp_path / "runs" / reply["run"]
        assert _call(port, "POST", "/api/estop", {}, host="rig.lab")[1]["state"] == "tripped"
        _wait(lambda: (run_dir / "stop.json").is_file(), 20.0, "the run's stop document")
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(30) == 0
        assert json.loads((run_dir / "stop.json").read_text())["trip"]["reason"] == "e-stop pressed"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def test_a_closed_console_never_stops_the_run_record_loop_in_a_thread(tmp_path: Path) -> None:
    _closed_console_run(tmp_path, "thread")


def test_a_closed_console_never_stops_the_run_record_loop_in_a_process(tmp_path: Path) -> None:
    _closed_console_run(tmp_path, "process")


def test_stop_json_says_who_stopped_the_run(server: PanelServer) -> None:
    panel = server.panel
    first = _start(server)["run"]
    assert _call(server.port, "POST", "/api/estop", {})[0] == 200
    _wait(lambda: (panel.out / first / "stop.json").is_file(), 10.0, "the e-stopped run's end")
    assert _call(server.port, "POST", "/api/reset", {})[0] == 200
    second = _start(server)["run"]
    assert _call(server.port, "POST", "/api/stop", {})[0] == 200
    _wait(lambda: (panel.out / second / "stop.json").is_file(), 10.0, "the stopped run's end")
    assert json.loads((panel.out / first / "stop.json").read_text())["reason"] == "e-stop"
    assert json.loads((panel.out / second / "stop.json").read_text())["reason"] == "operator"


# -- item 8: the minor server defects -------------------------------------------------------
async def _bokeh_socket(base: str, ws_base: str, token: str | None) -> str:
    """Bokeh's page WebSocket as a script opens it: the page's session token, no cookie."""
    query = f"?token={token}" if token else ""
    async with aiohttp.ClientSession(cookie_jar=aiohttp.DummyCookieJar()) as http_:
        async with http_.get(f"{base}/{query}") as page:
            assert page.status == 200
            session_token = re.findall(r'"token":"([^"]+)"', await page.text())[0]
        async with http_.ws_connect(
            f"{ws_base}/ws{query}", protocols=("bokeh", session_token), headers={"Origin": base}
        ) as ws:
            msg = await ws.receive(timeout=10.0)
            return str(msg.data)


def test_bokehs_socket_with_a_token_in_the_query_and_no_cookie_opens(tmp_path: Path) -> None:
    srv = _serve(tmp_path, token="s3cret")
    try:
        base = f"http://127.0.0.1:{srv.port}"
        assert '"ACK"' in asyncio.run(_bokeh_socket(base, f"ws://127.0.0.1:{srv.port}", "s3cret"))
        assert (
            _call(srv.port, "GET", "/ws", headers={"Connection": "Upgrade", "Upgrade": "websocket"})[0] == 401
        )
    finally:
        srv.stop()
        srv.panel.close()


def _ipv6_loopback() -> bool:
    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.skipif(not _ipv6_loopback(), reason="no IPv6 loopback here")
def test_the_panel_serves_on_ipv6_loopback(tmp_path: Path) -> None:
    srv = _serve(tmp_path, host="::1")
    try:
        assert srv.url == f"http://[::1]:{srv.port}/"
        assert _call(srv.port, "GET", "/api/state", host="::1", address="::1")[0] == 200
        base = f"http://[::1]:{srv.port}"
        assert '"ACK"' in asyncio.run(_bokeh_socket(base, f"ws://[::1]:{srv.port}", None))
    finally:
        srv.stop()
        srv.panel.close()


def test_the_access_log_goes_to_logging_at_debug_level(
    server: PanelServer, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level("DEBUG")
    assert _call(server.port, "GET", "/api/no-such-route")[0] == 404
    _wait(lambda: any("/api/no-such-route" in r.getMessage() for r in caplog.records), 5.0, "the access line")
    lines = [r for r in caplog.records if "/api/no-such-route" in r.getMessage()]
    assert all(r.name == "hamlab.panel.access" and r.levelname == "DEBUG" for r in lines), lines


def _sigint_ignored(pid: int) -> bool:
    status = Path(f"/proc/{pid}/status").read_text()
    ignored = int(re.search(r"SigIgn:\s*([0-9a-f]+)", status).group(1), 16)  # type: ignore[union-attr]
    return bool(ignored & (1 << (signal.SIGINT - 1)))


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="needs /proc")
def test_the_spare_loop_process_ignores_ctrl_c_from_its_first_instruction(tmp_path: Path) -> None:
    """Ctrl-C reaches the whole process group: a spare loop process still importing must
    not print a KeyboardInterrupt traceback. It is spawned with SIGINT ignored (from the
    main thread), which it keeps until a run installs the runner's own handler."""
    assert threading.current_thread() is threading.main_thread()
    panel = Panel(_factory(), tmp_path / "runs", settings=CALM, loop="process")
    try:
        spare = panel._next
        assert spare is not None and spare.pid is not None
        assert _sigint_ignored(spare.pid)  # at once: before it has imported anything
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # ours is as it was
    finally:
        panel.close()
