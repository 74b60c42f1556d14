"""The live front panel: its HTTP API, telemetry over the WebSocket, the control policy
(one controller, read-only watchers, a run never left unattended), and the page itself in
a headless browser when Debian's chromium is installed.

Every test runs a real server on a free port over the simulated rig in wall-clock time.
"""

from __future__ import annotations

import asyncio
import contextlib
import faulthandler
import functools
import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

aiohttp = pytest.importorskip("aiohttp")

from hamlab import load_preset  # noqa: E402
from hamlab.panel.server import PanelServer  # noqa: E402
from hamlab.panel.state import Panel  # noqa: E402
from hamlab.rig.runner import RunnerSettings  # noqa: E402
from hamlab.rig.simulated import SimulatedRig  # noqa: E402

RIG = load_preset("thesis")
# Generous: a loaded CI machine must not trip it (no overrun trip: > 100 of 100 cannot happen).
CALM = RunnerSettings(watchdog_s=0.5, max_missed_in_window=100)
#: Wall-clock tests (``pytest -m "not realtime"`` leaves them out); no reruns: a safety test
#: that fails only sometimes is a defect to find, not to retry.
pytestmark = pytest.mark.realtime


class Client:
    """A script's view of the API (the same calls the page makes)."""

    def __init__(self, base: str, client: str, token: str | None = None) -> None:
        self.base, self.client, self.token = base.rstrip("/"), client, token

    def call(self, method: str, path: str, body: Any = None, *, raw: bytes | None = None) -> tuple[int, Any]:
        headers = {"X-Hamlab-Client": self.client, "Content-Type": "application/json"}
        if self.token:
            headers["X-Hamlab-Token"] = self.token
        data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
        req = urllib.request.Request(self.base + path, method=method, data=data, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=30) as r:  # a start waits up to 20 s (START_WAIT_S)
                payload = r.read()
                status = r.status
        except urllib.error.HTTPError as e:
            payload, status = e.read(), e.code
            e.close()
        try:
            return status, json.loads(payload)
        except ValueError:
            return status, payload

    def state(self) -> dict[str, Any]:
        status, s = self.call("GET", "/api/state")
        assert status == 200, s
        return s  # type: ignore[no-any-return]


@pytest.fixture(params=["thread", "process"])
def server(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[PanelServer]:
    """A panel whose loop runs in a thread (200 Hz: it shares the GIL with the server and
    the test's clients) or in its own process (``hamlab panel``'s default)."""
    factory = functools.partial(SimulatedRig, RIG, plant="twin", rate_hz=200.0, watchdog_s=0.5, linger_s=0.0)
    panel = Panel(factory, tmp_path / "runs", settings=CALM, loop=request.param)
    srv = PanelServer(panel, "127.0.0.1", 0).start()
    try:
        yield srv
    finally:
        srv.stop()
        panel.close()


def _base(srv: PanelServer) -> str:
    return f"http://127.0.0.1:{srv.port}"


def _wait(cond: Any, timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.05)
    faulthandler.dump_traceback(sys.stderr)  # where the threads are, for a timed-out wait
    raise AssertionError(f"timed out waiting for {what}")


def _start_manual(c: Client, srv: PanelServer, **extra: Any) -> None:
    status, body = c.call("POST", "/api/start", {"reference": {"kind": "manual", "angle_deg": 0.0}, **extra})
    assert status == 200, body
    _wait(lambda: c.state()["timing"]["samples"] > 200, 20.0, "the first samples")


def test_api_run_reference_gains_estop_and_past_runs(server: PanelServer) -> None:
    c = Client(_base(server), "operator")
    s = c.state()
    assert s["state"] == "idle" and s["controller"]["name"] == "backstepping"
    assert {f["name"] for f in s["controller"]["fields"]} >= {"gain", "k1_per_s"}
    _start_manual(c, server)
    s = c.state()
    assert s["state"] == "running" and s["run"].startswith("panel-") and s["control"]["you"]
    assert Path(s["run_dir"]).name == s["run"]
    assert s["timing"]["lateness_p99_ms"] is not None and s["timing"]["missed_deadlines"] >= 0

    # move the manual reference: the loop follows (ramped, no trip)
    assert c.call("POST", "/api/reference", {"angle_deg": 10.0})[0] == 200
    panel = server.panel
    assert panel.session is not None
    session = panel.session
    # ramped at 30°/s: 0.33 s to get there; the loop's own record says when it has
    _wait(lambda: abs(session.rows[-1][5] - 0.1745) < 0.01, 20.0, "the reference to reach 10°")
    assert not session.tripped
    assert c.state()["reference"]["angle_deg"] == 10.0

    # a gain change shows in the state and is logged
    status, body = c.call("POST", "/api/params", {"changes": {"gain": 12.5}})
    assert status == 200, body
    assert c.state()["controller"]["settings"]["gain"] == 12.5
    # a bad gain: 400, one line naming the field, nothing changed
    status, body = c.call("POST", "/api/params", {"changes": {"gain": -3}})
    assert status == 400 and "gain" in body["error"] and "\n" not in body["error"]
    status, body = c.call("POST", "/api/params", {"changes": {"no_such_gain": 1.0}})
    assert status == 400 and "no_such_gain" in body["error"]
    assert c.state()["controller"]["settings"]["gain"] == 12.5
    # bad JSON and bad values: 400 with a message naming the field, never a traceback
    status, body = c.call("POST", "/api/reference", raw=b"{not json")
    assert status == 400 and "JSON" in body["error"]
    status, body = c.call("POST", "/api/reference", {"angle_deg": "ten"})
    assert status == 400 and "angle_deg" in body["error"]
    status, body = c.call("POST", "/api/reference", {"angle_deg": 80.0})
    assert status == 400 and "outside" in body["error"]
    assert c.state()["state"] == "running"

    # e-stop: tripped, with the reason
    assert c.call("POST", "/api/estop", {})[0] == 200
    _wait(lambda: not panel.running, 5.0, "the run to end")
    s = c.state()
    assert s["state"] == "tripped" and s["trip"]["reason"] == "e-stop pressed"
    run_dir = Path(s["run_dir"])
    events = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()]
    kinds = [e["event"] for e in events]
    assert "param-change" in kinds and "operator-estop" in kinds and "trip" in kinds
    change = next(e for e in events if e["event"] == "param-change")
    assert change["after"] == {"gain": 12.5} and change["before"] == {"gain": 10.0}
    assert change["applied"] == {"gain": 12.5}  # what the loop's own controller then held

    # the e-stop latches: no new run until the operator who holds control resets it
    status, body = c.call("POST", "/api/start", {})
    assert status == 409 and "latched" in body["error"]
    assert c.call("POST", "/api/reset", {})[0] == 200

    # a second run (a sine), stopped normally: both listed with their metrics
    status, body = c.call(
        "POST", "/api/start", {"reference": {"kind": "sine", "amplitude_deg": 10, "frequency_hz": 0.5}}
    )
    assert status == 200, body
    _wait(lambda: c.state()["timing"]["samples"] > 1500, 20.0, "1.5 s of samples")
    assert c.call("POST", "/api/stop", {})[0] == 200
    _wait(lambda: not panel.running, 5.0, "the run to stop")
    s = c.state()
    assert s["state"] == "idle" and s["trip"] is None
    runs = s["runs"]
    assert len(runs) == 2 and all(r["completed"] for r in runs)
    assert runs[0]["name"] == s["run"] and runs[0]["trip"] is None
    assert runs[0]["metrics"]["max_error_deg"] is not None and runs[0]["metrics"]["max_error_deg"] < 5.0
    assert runs[1]["trip"] == "e-stop pressed"
    # download a past run's signals
    with urllib.request.urlopen(f"{_base(server)}/api/runs/{runs[1]['name']}/signals.csv") as r:
        head = r.read().decode().splitlines()
    assert head[0].startswith("time_s,lateness_s") and len(head) > 100
    assert c.call("GET", "/api/runs/..%2F..%2Fetc/signals.csv")[0] == 404


def test_start_refuses_bad_bodies_with_one_line(server: PanelServer) -> None:
    c = Client(_base(server), "operator")
    cases = [
        ({"reference": {"kind": "ramp"}}, "reference.kind"),
        ({"reference": {"kind": "sine", "amplitude_deg": 60}}, "outside"),
        ({"reference": {"kind": "sine", "frequency_hz": -1}}, "frequency_hz"),
        ({"controller": "lqr"}, "controller"),
        ({"duration_s": "long"}, "duration_s"),
        ({"speed": 3}, "speed"),
    ]
    for body, word in cases:
        status, reply = c.call("POST", "/api/start", body)
        assert status == 400 and word in reply["error"], (body, reply)
    assert c.call("POST", "/api/start", raw=b"[1, 2]")[1]["error"] == "body: expected a JSON object"
    assert c.state()["state"] == "idle"


async def _count_messages(url: str, seconds: float) -> list[dict[str, Any]]:
    got: list[dict[str, Any]] = []
    async with aiohttp.ClientSession() as http, http.ws_connect(url) as ws:
        t_end = asyncio.get_running_loop().time() + seconds
        while (left := t_end - asyncio.get_running_loop().time()) > 0:
            try:
                msg = await asyncio.wait_for(ws.receive(), timeout=left)
            except TimeoutError:
                break
            if msg.type == aiohttp.WSMsgType.TEXT:
                got.append(json.loads(msg.data))
    return got


def test_websocket_streams_telemetry_at_20_per_second_or_more(server: PanelServer) -> None:
    c = Client(_base(server), "operator")
    _start_manual(c, server)
    # the operator's own page: its socket keeps it present (a watcher's would not)
    ws_url = f"ws://127.0.0.1:{server.port}/api/ws?client=operator"
    got = asyncio.run(_count_messages(ws_url, 2.0))
    telemetry = [m for m in got if m["type"] == "telemetry"]
    assert len(telemetry) / 2.0 >= 20.0, len(telemetry)
    points = [len(m["signals"]["time_s"]) for m in telemetry]
    assert max(points) <= 200 and sum(points) > 100
    t = [x for m in telemetry for x in m["signals"]["time_s"]]
    assert t == sorted(t) and len(set(t)) == len(t)  # every sample once, in order
    last = telemetry[-1]
    assert last["state"] == "running" and last["you_control"] and last["held"]
    assert last["signals"]["biceps_pressure_pa"][-1] > 0  # the twin's line pressures
    assert c.call("POST", "/api/stop", {})[0] == 200


def test_two_clients_the_second_is_read_only(server: PanelServer) -> None:
    first, second = Client(_base(server), "first"), Client(_base(server), "second")
    assert first.call("POST", "/api/claim", {})[0] == 200
    status, body = second.call("POST", "/api/claim", {})
    assert status == 403 and "read-only" in body["error"]
    assert second.call("POST", "/api/start", {})[0] == 403
    _start_manual(first, server)
    for path, body in (
        ("/api/reference", {"angle_deg": 5.0}),
        ("/api/params", {"changes": {"gain": 11.0}}),
        ("/api/stop", {}),
        ("/api/controller", {"name": "pid"}),
    ):
        assert second.call("POST", path, body)[0] == 403, path
    s2 = second.state()
    assert s2["state"] == "running" and s2["control"] == {"held": True, "you": False}
    assert first.state()["control"]["you"]
    # released, the second may take control (and stop the run)
    assert first.call("POST", "/api/release", {})[0] == 200
    assert second.call("POST", "/api/stop", {})[0] == 200
    _wait(lambda: not server.panel.running, 5.0, "the run to stop")
    assert second.state()["state"] == "idle"


async def _hold_socket(url: str, seconds: float) -> None:
    async with aiohttp.ClientSession() as http, http.ws_connect(url) as ws:
        t_end = asyncio.get_running_loop().time() + seconds
        while asyncio.get_running_loop().time() < t_end:
            await ws.receive(timeout=1.0)


def test_a_gone_controller_stops_the_run_after_2_s(server: PanelServer) -> None:
    c = Client(_base(server), "tab")
    _start_manual(c, server)
    # its WebSocket open and no API call for 3 s: present, still running
    asyncio.run(_hold_socket(f"ws://127.0.0.1:{server.port}/api/ws?client=tab", 3.0))
    assert server.panel.running and server.panel.session is not None
    assert not server.panel.session.tripped
    t_closed = time.monotonic()
    # the tab closes: within 2 s (+ a tick) the run is stopped safely, the reason logged
    _wait(lambda: not server.panel.running, 4.0, "the unattended run to stop")
    gone_after = time.monotonic() - t_closed
    assert 1.9 <= gone_after <= 3.5, gone_after
    s = Client(_base(server), "watcher").state()
    assert s["state"] == "tripped" and "controlling client was gone" in s["trip"]["detail"]
    assert s["control"]["held"] is False  # control is free again
    events = [json.loads(x) for x in (Path(s["run_dir"]) / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "controller-gone" for e in events)
    assert server.panel.session.last_command == 0.0  # the safe command


def test_token_is_required_when_the_server_has_one(tmp_path: Path) -> None:
    panel = Panel(
        functools.partial(SimulatedRig, RIG, rate_hz=200.0, watchdog_s=0.5, linger_s=0.0),
        tmp_path / "runs",
        settings=CALM,
    )
    srv = PanelServer(panel, "127.0.0.1", 0, token="s3cret").start()
    try:
        assert Client(_base(srv), "x").call("GET", "/api/state")[0] == 401
        assert Client(_base(srv), "x", token="s3cret").call("GET", "/api/state")[0] == 200
        assert "token=s3cret" in srv.url
    finally:
        srv.stop()
        panel.close()


@pytest.mark.parametrize("loop", ["thread", "process"])
def test_closing_the_panel_mid_run_leaves_the_rig_safe(tmp_path: Path, loop: str) -> None:
    """Ctrl-C on ``hamlab panel`` closes the server and the panel: a running session ends
    at the next sample, in the safe state, its record complete."""
    factory = functools.partial(SimulatedRig, RIG, plant="twin", rate_hz=200.0, watchdog_s=0.5, linger_s=0.0)
    panel = Panel(factory, tmp_path / "runs", settings=CALM, loop=loop)
    srv = PanelServer(panel, "127.0.0.1", 0).start()
    c = Client(_base(srv), "operator")
    _start_manual(c, srv)
    session, run_dir = panel.session, panel.run_dir
    assert session is not None and run_dir is not None
    srv.stop()
    panel.close()
    assert not panel.running and session.last_command == 0.0
    stop = json.loads((run_dir / "stop.json").read_text())
    assert stop["completed"] and stop["reason"] == "operator"
    events = [json.loads(x) for x in (run_dir / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "operator-stop" and "closing" in e.get("message", "") for e in events)


# -- the loop in its own process (``hamlab panel --loop process``) ---------------------------
def _events(run_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (run_dir / "events.jsonl").read_text().splitlines()]


def _process_gone(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return True
    return "State:\tZ" in status  # a zombie has ended; only its parent's wait is left


@contextlib.contextmanager
def _panel_cli(out: Path, **popen: Any) -> Iterator[tuple[subprocess.Popen[str], Client]]:
    """``hamlab panel`` as a user starts it (200 Hz, the twin), and a client of its API."""
    cmd = [sys.executable, "-m", "hamlab", "panel", "--port", "0", "--rate", "200", "--out", str(out),
           "--plant", "twin", "--watchdog", "500", "--max-missed", "100"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        while line and " at http" not in line:
            line = proc.stdout.readline()
        assert " at http" in line, line
        yield proc, Client(line.split(" at ", 1)[1].strip(), "script")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if proc.stdout is not None:
            proc.stdout.close()


def test_a_killed_loop_process_is_a_trip_and_the_panel_makes_the_rig_safe(tmp_path: Path) -> None:
    """The loop's process dies without finishing (kill -9, a crashing driver): the panel
    reports a hardware trip with the reason, records it in the run's events, and writes
    the safe command from its own process; the next run starts normally."""
    factory = functools.partial(SimulatedRig, RIG, plant="twin", rate_hz=200.0, watchdog_s=0.5, linger_s=0.0)
    panel = Panel(factory, tmp_path / "runs", settings=CALM, loop="process")
    try:
        panel.start("op", {"reference": {"kind": "sine", "amplitude_deg": 10, "frequency_hz": 0.5}})
        _wait(lambda: len(panel.session.rows) > 100, 30.0, "the first samples")  # type: ignore[union-attr]
        pid = panel.snapshot("op")["loop"]["pid"]
        assert panel.snapshot("op")["loop"]["mode"] == "process" and pid != os.getpid()
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        while panel.state != "tripped" and time.monotonic() < t_kill + 10.0:
            time.sleep(0.0005)
        shown_s = time.monotonic() - t_kill
        # seen as the loop's process began to exit (the pipe closes only once the kernel has
        # freed its memory: 0.1-0.3 s here, shown as "running" meanwhile)
        assert shown_s < 0.05, f"the panel said running for {shown_s * 1e3:.0f} ms after the loop died"
        _wait(lambda: not panel.running, 10.0, "the panel to see the loop's end")
        s = panel.snapshot("op")
        assert s["state"] == "tripped" and s["trip"]["reason"] == "hardware backend failed"
        assert "ended without finishing" in s["trip"]["detail"] and "-9" in s["error"]
        assert panel.session is not None and panel.session.last_command == 0.0
        assert panel.run_dir is not None
        assert any(e["event"] == "error" and "made safe" in e["message"] for e in _events(panel.run_dir))
        # the next run: a fresh process
        panel.start("op", {"reference": {"kind": "manual", "angle_deg": 0.0}, "duration_s": 1.0})
        panel.wait(30.0)
        assert panel.result is not None and panel.result.stopped_by == "clock", panel.error
        assert panel.snapshot("op")["loop"]["pid"] != pid
    finally:
        panel.close()


def test_a_killed_panel_process_trips_its_loop_to_safe(tmp_path: Path) -> None:
    """``hamlab panel`` killed with SIGKILL mid-run (no Ctrl-C, no cleanup): its loop's
    process sees the pipe close, trips to the safe state at once and ends the run with a
    complete run directory that says why."""
    with _panel_cli(tmp_path / "runs") as (proc, c):
        status, body = c.call("POST", "/api/start", {"reference": {"kind": "manual", "angle_deg": 5.0}})
        assert status == 200, body
        _wait(lambda: c.state()["timing"]["samples"] > 200, 30.0, "the first samples")
        s = c.state()
        pid, run_dir = s["loop"]["pid"], Path(s["run_dir"])
        killed_unix = time.time()
        proc.kill()
        proc.wait(10)
        _wait(lambda: (run_dir / "stop.json").is_file(), 10.0, "the loop to end its run")
        stop = json.loads((run_dir / "stop.json").read_text())
        assert stop["trip"]["reason"] == "e-stop pressed"
        assert "panel's process is gone" in stop["trip"]["detail"]
        assert stop["trip"]["command_after"] == 0.0
        assert any(e["event"] == "panel-gone" for e in _events(run_dir))
        frame = pd.read_csv(run_dir / "signals.csv")
        assert frame["input_applied_v"].iloc[-1] == 0.0
        # the trip ended the run: at most the closing safe row after the tripping sample
        assert len(frame[frame["time_s"] > stop["trip"]["t_s"] + 1.0 / 200.0 + 1e-9]) <= 1
        # seen as the panel's process began to exit, not when the kernel closed its pipe
        # (28 controller commands, 147 ms, after the kill): at most 50 ms of them at 200 Hz
        start = next(e for e in _events(run_dir) if e["event"] == "start")
        late = frame[(frame["time_s"] > killed_unix - start["unix_s"]) & (frame["tripped"] == 0.0)]
        assert len(late) <= 10, late[["time_s", "input_applied_v"]]
        _wait(lambda: _process_gone(pid), 10.0, "the loop's process to exit")


def test_the_panels_rig_factory_keeps_the_commands_set_fields() -> None:
    """``hamlab panel --set ...``: every run's rig (each made by the loop's process, outside
    the command) has the command's ``--set`` fields, not only the first."""
    import pickle

    from hamlab.cli.rig import RigFactory

    factory = RigFactory("sim", "", "thesis", "twin", 200.0, ({"joint": {"load_mass_kg": 0.9}}, ["x"]))
    rig = pickle.loads(pickle.dumps(factory))()
    assert rig.params.joint.load_mass_kg == 0.9 and rig.plant_kind == "twin" and rig.rate_hz == 200.0


def test_ctrl_c_on_the_panel_trips_its_loop_and_exits_cleanly(tmp_path: Path) -> None:
    """Ctrl-C in the terminal reaches the panel and its loop's process (one process group):
    the loop trips on SIGINT as a ``rig run`` does, the panel closes, no traceback."""
    with _panel_cli(tmp_path / "runs", start_new_session=True) as (proc, c):
        assert c.call("POST", "/api/start", {"reference": {"kind": "manual", "angle_deg": 5.0}})[0] == 200
        _wait(lambda: c.state()["timing"]["samples"] > 200, 30.0, "the first samples")
        run_dir = Path(c.state()["run_dir"])
        os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
        rest = proc.communicate(timeout=30)[0]
        assert proc.returncode == 0, rest
        assert "Traceback" not in rest, rest
        stop = json.loads((run_dir / "stop.json").read_text())
        assert stop["reason"] == "signal" and stop["trip"]["detail"] == "SIGINT"
        assert stop["trip"]["command_after"] == 0.0
