"""The panel's web server (aiohttp): static page, JSON API, telemetry over a WebSocket.

Everything the page does goes through the API below, the same one scripts and tests
use. Every call may carry ``X-Hamlab-Client: ID`` (who is calling; the control policy in
:mod:`hamlab.panel.state`) and, when the server requires one, the token as
``X-Hamlab-Token`` or ``?token=``.

=====================================  ==========================================================
``GET  /api/state``                     state, last trip, loop timing, controller, reference, runs
``POST /api/claim`` / ``/api/release``  take or give up control
``POST /api/start``                     ``{reference: {kind, ...}, controller, duration_s}``
``POST /api/stop``                      end the run normally at the next sample
``POST /api/estop``                     e-stop (any client)
``POST /api/controller``                ``{name}``: choose the controller (idle only)
``POST /api/params``                    ``{changes: {field: value}}``: live gains
``POST /api/reference``                 ``{angle_deg}``: the manual setpoint
``GET  /api/runs/NAME/signals.csv``     a past run's signals
``GET  /api/ws?client=ID``              telemetry, 25 messages/s
=====================================  ==========================================================

The broadcaster runs on the server's event loop in its own thread: it reads the session's
rows (never blocking the rig's loop) and enforces the 2-s-gone policy on every tick.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import sys
import threading
import weakref
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from hamlab.errors import ConfigError
from hamlab.panel.state import Panel, Refused

#: Seconds between telemetry messages (25 per second).
TICK_S = 0.04
STATIC = Path(__file__).parent / "static"
INSTALL_HINT = "hamlab panel needs aiohttp: pip install 'hamlab[panel]'"


def _aiohttp() -> Any:
    try:
        from aiohttp import web
    except ImportError:
        raise ConfigError(INSTALL_HINT) from None
    return web


def make_app(panel: Panel, token: str | None = None) -> Any:
    """The aiohttp application serving ``panel``."""
    web = _aiohttp()
    sockets: weakref.WeakKeyDictionary[Any, str] = weakref.WeakKeyDictionary()

    def client_of(request: Any) -> str:
        return str(request.headers.get("X-Hamlab-Client") or request.query.get("client") or "anonymous")[:100]

    def fail(status: int, message: str) -> Any:
        return web.json_response({"error": message}, status=status)

    async def guard_fn(request: Any, handler: Callable[[Any], Awaitable[Any]]) -> Any:
        if request.path.startswith("/api/"):
            if token is not None:
                given = request.headers.get("X-Hamlab-Token") or request.query.get("token") or ""
                if not hmac.compare_digest(given.encode(), token.encode()):
                    return fail(401, "this panel needs its token (the URL printed by `hamlab panel`)")
            origin = request.headers.get("Origin")
            if origin and urlsplit(origin).netloc != request.host:
                return fail(403, f"requests from another site ({origin}) are refused")
            if request.method == "POST" and request.content_type != "application/json":
                return fail(415, "POST bodies must be JSON (Content-Type: application/json)")
            panel.touch(client_of(request))
        try:
            return await handler(request)
        except web.HTTPException:
            raise
        except Refused as exc:
            return fail(exc.status, str(exc))
        except ConfigError as exc:
            return fail(400, str(exc).splitlines()[0] if str(exc) else "invalid request")
        except Exception as exc:  # one line to the client, never a traceback
            print(
                f"hamlab panel: {request.method} {request.path}: {type(exc).__name__}: {exc}", file=sys.stderr
            )
            return fail(500, f"{type(exc).__name__}: {exc}".splitlines()[0])

    guard = web.middleware(guard_fn)

    async def body_of(request: Any) -> dict[str, Any]:
        raw = await request.read()
        if not raw:
            return {}
        try:
            data = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise ConfigError(
                f"body: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
            ) from None
        if not isinstance(data, dict):
            raise ConfigError("body: expected a JSON object")
        return data

    async def index(_request: Any) -> Any:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def state(request: Any) -> Any:
        return web.json_response(panel.snapshot(client_of(request)))

    async def claim(request: Any) -> Any:
        panel.claim(client_of(request))
        return web.json_response({"control": True})

    async def release(request: Any) -> Any:
        panel.release(client_of(request))
        return web.json_response({"control": False})

    async def start(request: Any) -> Any:
        body = await body_of(request)
        # configure() and the run directory touch hardware and disk: off the event loop
        started = await asyncio.to_thread(panel.start, client_of(request), body)
        return web.json_response(started)

    async def stop(request: Any) -> Any:
        panel.stop(client_of(request))
        return web.json_response({"stopping": True})

    async def estop(request: Any) -> Any:
        panel.estop(client_of(request))
        return web.json_response({"estop": True, "state": panel.state})

    async def controller(request: Any) -> Any:
        body = await body_of(request)
        panel.select_controller(client_of(request), body.get("name"))
        return web.json_response({"controller": panel.controller.name})

    async def params(request: Any) -> Any:
        body = await body_of(request)
        settings = panel.set_params(client_of(request), body.get("changes", body))
        return web.json_response({"settings": settings})

    async def reference(request: Any) -> Any:
        body = await body_of(request)
        panel.set_reference(client_of(request), body)
        return web.json_response({"reference": panel.reference_spec})

    async def download(request: Any) -> Any:
        name = request.match_info["name"]
        path = panel.run_file(name)
        return web.FileResponse(
            path, headers={"Content-Disposition": f'attachment; filename="{name}-signals.csv"'}
        )

    async def ws_handler(request: Any) -> Any:
        ws = web.WebSocketResponse(heartbeat=1.0)
        await ws.prepare(request)
        client = client_of(request)
        sockets[ws] = client
        panel.socket_opened(client)
        try:
            await ws.send_str(json.dumps({"type": "hello", **panel.snapshot(client)}))
            async for _msg in ws:  # the page only listens; anything it sends counts as presence
                panel.touch(client)
        finally:
            sockets.pop(ws, None)
            panel.socket_closed(client)
        return ws

    async def broadcast(app: Any) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += TICK_S
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if next_t < loop.time() - 1.0:  # fell far behind: do not burst
                next_t = loop.time()
            try:
                panel.enforce_presence()
                msg = panel.telemetry()
            except Exception as exc:  # keep the server up; say so once per tick
                print(f"hamlab panel: telemetry: {type(exc).__name__}: {exc}", file=sys.stderr)
                continue
            targets = list(sockets.items())
            if not targets:
                continue
            owner = panel.owner

            async def send(ws: Any, client: str, msg: dict[str, Any], owner: str | None) -> None:
                text = json.dumps({**msg, "you_control": client == owner})
                try:
                    await asyncio.wait_for(ws.send_str(text), timeout=1.0)
                except (TimeoutError, ConnectionError, RuntimeError):
                    await ws.close()

            await asyncio.gather(*(send(ws, c, msg, owner) for ws, c in targets if not ws.closed))

    tasks: list[asyncio.Task[None]] = []

    async def on_startup(app: Any) -> None:
        tasks.append(asyncio.create_task(broadcast(app)))

    async def on_shutdown(app: Any) -> None:
        task = tasks.pop()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        for ws in list(sockets):
            await ws.close(code=1001, message=b"the panel is closing")

    app = web.Application(middlewares=[guard])
    app.router.add_get("/", index)
    app.router.add_static("/static/", STATIC)
    app.router.add_get("/api/state", state)
    app.router.add_post("/api/claim", claim)
    app.router.add_post("/api/release", release)
    app.router.add_post("/api/start", start)
    app.router.add_post("/api/stop", stop)
    app.router.add_post("/api/estop", estop)
    app.router.add_post("/api/controller", controller)
    app.router.add_post("/api/params", params)
    app.router.add_post("/api/reference", reference)
    app.router.add_get("/api/runs/{name}/signals.csv", download)
    app.router.add_get("/api/ws", ws_handler)
    app.on_startup.append(on_startup)
    app.on_shutdown.append(on_shutdown)
    return app


class PanelServer:
    """The server on its own event loop in a thread: ``start()``, ``url``, ``stop()``."""

    def __init__(self, panel: Panel, host: str = "127.0.0.1", port: int = 8050, token: str | None = None):
        self.panel = panel
        self.host = host
        self.port = port
        self.token = token
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="hamlab-panel-server", daemon=True)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        query = f"?token={self.token}" if self.token else ""
        return f"http://{host}:{self.port}/{query}"

    def start(self) -> PanelServer:
        self._thread.start()
        self._ready.wait(30.0)
        if self._error is not None:
            raise self._error
        return self

    def _main(self) -> None:
        web = _aiohttp()
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            runner = web.AppRunner(make_app(self.panel, self.token), handle_signals=False)
            loop.run_until_complete(runner.setup())
            try:
                site = web.TCPSite(runner, self.host, self.port)
                loop.run_until_complete(site.start())
                self.port = int(runner.addresses[0][1])
                self._stop = asyncio.Event()
            except BaseException as exc:
                loop.run_until_complete(runner.cleanup())
                self._error = ConfigError(f"--host {self.host} --port {self.port}: cannot listen ({exc})")
                return
            finally:
                self._ready.set()
            loop.run_until_complete(self._stop.wait())
            loop.run_until_complete(runner.cleanup())
        except BaseException as exc:
            self._error = exc
        finally:
            self._ready.set()
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.run_until_complete(loop.shutdown_default_executor())
            loop.close()

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread.is_alive():
            self._thread.join(30.0)
