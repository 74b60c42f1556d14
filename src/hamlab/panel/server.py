"""The panel's web server: a Bokeh server (the page) and a JSON API, on one Tornado loop.

The page (:mod:`hamlab.panel.page`) is a Bokeh document: its widgets call the same
:class:`~hamlab.panel.state.Panel` methods as the API below, and its plots are
``ColumnDataSource`` streams over Bokeh's own WebSocket. Bokeh ships its browser side
(BokehJS) in its wheel, so nothing is fetched from a CDN and no third-party JavaScript
lives in this repository.

Every request passes :mod:`hamlab.panel.guard` first (the allowed host names, the
same-origin rule, the token, bounded bodies), on every route, Bokeh's included. Every API
call may carry ``X-Hamlab-Client: ID`` (who is calling; the control policy in
:mod:`hamlab.panel.state`) and, when the server requires one, the token as
``X-Hamlab-Token``, ``?token=`` or the ``hamlab_token`` cookie the page sets.

=====================================  ==========================================================
``GET  /api/state``                     state, last trip, e-stop latch, timing, controller, runs
``POST /api/claim`` / ``/api/release``  take or give up control
``POST /api/start``                     ``{reference: {kind, ...}, controller, duration_s}``;
                                        answers after the run's first sample, or its error
``POST /api/stop``                      end the run normally at the next sample
``POST /api/estop``                     e-stop (any client, any body): answers once the loop
                                        has latched the trip, ``"state": "tripped"``
``POST /api/reset``                     reset a latched e-stop (the client in control)
``POST /api/controller``                ``{name}``: choose the controller (idle only)
``POST /api/params``                    ``{changes: {field: value}}``: live gains, bounded
``POST /api/reference``                 ``{angle_deg}``: the manual setpoint
``GET  /api/runs/NAME/signals.csv``     a past run's signals
``GET  /api/ws?client=ID``              telemetry, 25 messages/s (for scripts); send
                                        ``{"type": "estop"}`` or ``{"type": "reset"}``
=====================================  ==========================================================

The e-stop's path. Nothing the API does on the server's loop waits for the panel's lock,
a run's start or a past run's files: every other call runs in a worker thread, and
bodies are at most a few kB (parsed in that thread). The e-stop acts from its request's
headers (its body is never parsed), before any other work of its request, and an e-stop
message on the API's WebSocket is acted on before anything else the message could mean.

One producer: a periodic callback on the server's loop (every :data:`TICK_S`) enforces
the 2-s-gone policy, takes the telemetry since the last tick from the session (never
blocking the rig's loop) and fans it out to the API's sockets and to every open page.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
from collections.abc import Callable, Iterable
from typing import Any
from urllib.parse import urlsplit

from hamlab.errors import ConfigError
from hamlab.panel.guard import (
    MAX_BODY_BYTES,
    MAX_MESSAGE_BYTES,
    TOKEN_COOKIE,
    HostAllowList,
    netloc,
    parse_body,
    refusal,
    token_ok,
)
from hamlab.panel.state import Panel, Refused

#: Seconds between telemetry ticks (25 per second).
TICK_S = 0.04
#: How long the e-stop's reply waits for the loop to latch the trip (it answers 504 after).
ESTOP_CONFIRM_S = 2.0
#: Largest message of a page's Bokeh WebSocket (widget changes: far less).
BOKEH_MESSAGE_BYTES = 64 * 1024
INSTALL_HINT = "hamlab panel needs Bokeh: pip install 'hamlab[panel]'"

log = logging.getLogger("hamlab.panel")
access_log = logging.getLogger("hamlab.panel.access")


def require_bokeh() -> None:
    """A clear error (with the install command) when Bokeh is missing."""
    try:
        import bokeh  # noqa: F401
    except ImportError:
        raise ConfigError(INSTALL_HINT) from None


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


class Hub:
    """Where telemetry goes: the API's sockets and the open pages' callbacks."""

    def __init__(self, panel: Panel) -> None:
        self.panel = panel
        self.sockets: set[Any] = set()
        self.pages: dict[str, Callable[[dict[str, Any]], None]] = {}
        self.ticks = 0

    def tick(self) -> None:
        panel = self.panel
        try:
            panel.enforce_presence()
            msg = panel.telemetry()
        except Exception as exc:  # keep the server up; say so once per tick
            log.error("telemetry: %s: %s", type(exc).__name__, exc)
            return
        self.ticks += 1
        owner = panel.owner
        for ws in list(self.sockets):
            try:
                ws.write_message(json.dumps({**msg, "you_control": ws.client == owner}))
            except Exception:  # a closed socket: forget it
                self.sockets.discard(ws)
        for push in list(self.pages.values()):
            push(msg)


def _log_request(handler: Any) -> None:
    """Tornado's access log, to the logging system at debug level (never the console)."""
    request = handler.request
    access_log.debug(
        "%d %s %s (%s) %.2f ms",
        handler.get_status(),
        request.method,
        request.uri,
        request.remote_ip,
        1e3 * request.request_time(),
    )


def _command(message: str | bytes) -> str:
    """What a message on the API's WebSocket asks: "estop", "reset", or "" (presence)."""
    text = (message.decode("utf-8", "replace") if isinstance(message, bytes) else message).strip()
    if text in ("estop", "reset"):
        return text
    try:
        data = json.loads(text)
    except (ValueError, RecursionError):
        return ""
    kind = data.get("type") if isinstance(data, dict) else None
    return kind if kind in ("estop", "reset") else ""


async def _estop_taken(panel: Panel) -> bool:
    """Wait (at most :data:`ESTOP_CONFIRM_S`, never blocking the loop) for the loop to latch."""
    loop = asyncio.get_running_loop()
    t_end = loop.time() + ESTOP_CONFIRM_S
    while not panel.estop_confirmed():
        if loop.time() > t_end:
            return False
        await asyncio.sleep(0.0005)
    return True


def make_application(
    panel: Panel, hub: Hub, token: str | None, hosts: HostAllowList | None = None
) -> tuple[list[Any], Any]:
    """The API's Tornado routes and Bokeh's auth provider (the token on page and socket)."""
    from bokeh.server.auth_provider import AuthProvider
    from tornado.ioloop import IOLoop
    from tornado.web import RequestHandler, stream_request_body
    from tornado.websocket import WebSocketClosedError, WebSocketHandler

    allowed = hosts if hosts is not None else HostAllowList("127.0.0.1")

    def client_of(handler: Any) -> str:
        return str(
            handler.request.headers.get("X-Hamlab-Client")
            or handler.get_query_argument("client", None)
            or "anonymous"
        )[:100]

    def in_worker(fn: Callable[[], Any]) -> Any:
        return IOLoop.current().run_in_executor(None, fn)

    @stream_request_body
    class Api(RequestHandler):
        """Checks from the headers (the body is read only if they pass, at most
        :data:`MAX_BODY_BYTES`), then the call in a worker thread."""

        _body: bytearray

        def check_xsrf_cookie(self) -> None:  # JSON API: the Origin and token checks
            return

        def prepare(self) -> None:
            self._body = bytearray()
            why = refusal(self.request, allowed, token)  # the gate did; the routes hold alone too
            if why is not None:
                self.fail(*why)
                return
            if self.request.method == "POST":
                ctype = self.request.headers.get("Content-Type", "").split(";")[0].strip()
                if ctype != "application/json":
                    self.fail(415, "POST bodies must be JSON (Content-Type: application/json)")
                    return
            length = self.request.headers.get("Content-Length")
            if length is not None and (not length.strip().isdigit() or int(length) > MAX_BODY_BYTES):
                self.too_large(length)
                return
            set_max = getattr(self.request.connection, "set_max_body_size", None)
            if set_max is not None:  # a chunked body is counted in data_received (413 there)
                set_max(64 * MAX_BODY_BYTES)
            panel.touch(client_of(self))

        def data_received(self, chunk: bytes) -> None:
            if self._finished:
                return
            self._body += chunk
            if len(self._body) > MAX_BODY_BYTES:
                self.too_large(f"more than {MAX_BODY_BYTES}")

        def too_large(self, length: str) -> None:
            self.fail(413, f"body: {length[:40]} bytes; at most {MAX_BODY_BYTES} (every API body is small)")

        def fail(self, status: int, message: str) -> None:
            self.set_status(status)
            self.set_header("Content-Type", "application/json")
            self.set_header("Cache-Control", "no-store")
            self.finish(json.dumps({"error": message}))

        def reply(self, data: Any) -> None:
            self.set_header("Content-Type", "application/json")
            self.set_header("Cache-Control", "no-store")
            self.finish(json.dumps(data))

        def body(self) -> dict[str, Any]:
            return parse_body(bytes(self._body))

        async def guarded(self, action: Callable[[], Any]) -> None:
            """``action`` in a worker thread (it may wait for the panel's lock, a disk, a
            rig): the loop that serves the e-stop waits for none of them."""
            try:
                result = await in_worker(action)
            except Refused as exc:
                self.fail(exc.status, _one_line(exc))
            except ConfigError as exc:
                self.fail(400, _one_line(exc) if str(exc) else "invalid request")
            except Exception as exc:  # one line to the client, never a traceback
                log.error("%s %s: %r", self.request.method, self.request.path, exc)
                self.fail(500, f"{type(exc).__name__}: {exc}".splitlines()[0])
            else:
                self.reply(result)

    class State(Api):
        async def get(self) -> None:
            client = client_of(self)
            await self.guarded(lambda: panel.snapshot(client))

    def post_route(action: Callable[[Api], Any]) -> type[Api]:
        class Route(Api):
            async def post(self) -> None:
                await self.guarded(lambda: action(self))

        return Route

    def claim(h: Api) -> Any:
        panel.claim(client_of(h))
        return {"control": True}

    def release(h: Api) -> Any:
        panel.release(client_of(h))
        return {"control": False}

    def stop(h: Api) -> Any:
        panel.stop(client_of(h))
        return {"stopping": True}

    def reset(h: Api) -> Any:
        record = panel.reset(client_of(h))
        return {"reset": True, "state": panel.state, **record}

    def controller(h: Api) -> Any:
        panel.select_controller(client_of(h), h.body().get("name"))
        return {"controller": panel.controller.name}

    def params(h: Api) -> Any:
        body = h.body()
        return {"settings": panel.set_params(client_of(h), body.get("changes", body))}

    def reference(h: Api) -> Any:
        panel.set_reference(client_of(h), h.body())
        return {"reference": panel.reference_spec}

    def start(h: Api) -> Any:
        return panel.start(client_of(h), h.body())  # configure() and the run folder: a worker's

    @stream_request_body
    class EStop(Api):
        """Acts from the headers: the host, origin and token checks, then the e-stop, before
        any body is read or presence counted; the reply (once the loop latched) follows the
        body, which is read and dropped (a body declared beyond the bound is not awaited)."""

        _answer: tuple[int, dict[str, Any]]

        async def prepare(self) -> None:  # type: ignore[override]
            self._body = bytearray()
            why = refusal(self.request, allowed, token)
            if why is not None:
                self.fail(*why)
                return
            client = client_of(self)
            told = panel.estop(client)
            panel.touch(client)
            if await _estop_taken(panel):
                self._answer = (200, {"estop": True, "state": panel.state, "run_told": told})
            else:
                late = f"e-stop sent; the loop did not confirm its trip within {ESTOP_CONFIRM_S:g} s"
                self._answer = (504, {"error": late})
            length = self.request.headers.get("Content-Length", "0").strip()
            chunked = "Transfer-Encoding" in self.request.headers
            if chunked or not length.isdigit() or int(length) > MAX_BODY_BYTES:
                self.post()  # answered now; the connection closes without reading the body

        def data_received(self, chunk: bytes) -> None:
            return  # the e-stop takes no body

        def post(self) -> None:
            status, data = self._answer
            self.set_status(status)
            self.reply(data)

    class Download(Api):
        async def get(self, name: str) -> None:
            try:
                path = await in_worker(lambda: panel.run_file(name))
            except Refused as exc:
                self.fail(exc.status, _one_line(exc))
                return
            self.set_header("Content-Type", "text/csv")
            self.set_header("Content-Disposition", f'attachment; filename="{name}-signals.csv"')
            with open(path, "rb") as f:  # in pieces, read by a worker: a long run is large
                while chunk := await in_worker(lambda: f.read(1 << 18)):
                    self.write(chunk)
                    await self.flush()
            self.finish()

    class Socket(WebSocketHandler):
        client = "anonymous"

        @property
        def max_message_size(self) -> int:
            return MAX_MESSAGE_BYTES

        def check_origin(self, origin: str) -> bool:
            return bool(urlsplit(origin).netloc.lower() == self.request.host.lower())

        def prepare(self) -> None:
            why = refusal(self.request, allowed, token)
            if why is not None:
                self.set_status(why[0])
                self.finish(json.dumps({"error": why[1]}))

        async def open(self) -> None:
            self.client = client_of(self)
            panel.socket_opened(self.client)
            hello = await in_worker(lambda: panel.snapshot(self.client))  # reads the disk
            self.send({"type": "hello", **hello})
            hub.sockets.add(self)  # telemetry after the hello

        def on_message(self, message: str | bytes) -> None:
            kind = _command(message)
            if kind == "estop":  # first, before anything else this message means
                panel.estop(self.client)
                IOLoop.current().spawn_callback(self._confirm)
            panel.touch(self.client)  # anything the client sends counts as presence
            if kind == "reset":
                IOLoop.current().spawn_callback(self._reset)

        def send(self, data: dict[str, Any]) -> None:
            with contextlib.suppress(WebSocketClosedError):
                self.write_message(json.dumps(data))

        async def _confirm(self) -> None:
            taken = await _estop_taken(panel)
            self.send({"type": "estop", "confirmed": taken, "state": panel.state})

        async def _reset(self) -> None:
            try:
                record = await in_worker(lambda: panel.reset(self.client))
            except (Refused, ConfigError) as exc:
                self.send({"type": "error", "error": _one_line(exc)})
            else:
                self.send({"type": "reset", "state": panel.state, **record})

        def on_close(self) -> None:
            hub.sockets.discard(self)
            panel.socket_closed(self.client)

    class Denied(RequestHandler):
        def get(self) -> None:
            self.set_status(401)
            self.set_header("Content-Type", "text/plain; charset=utf-8")
            self.finish("This hamlab panel needs its token: open the URL `hamlab panel` printed.\n")

    routes: list[Any] = [
        (r"/api/state", State),
        (r"/api/claim", post_route(claim)),
        (r"/api/release", post_route(release)),
        (r"/api/start", post_route(start)),
        (r"/api/stop", post_route(stop)),
        (r"/api/estop", EStop),
        (r"/api/reset", post_route(reset)),
        (r"/api/controller", post_route(controller)),
        (r"/api/params", post_route(params)),
        (r"/api/reference", post_route(reference)),
        (r"/api/runs/([^/]+)/signals\.csv", Download),
        (r"/api/ws", Socket),
        (r"/denied", Denied),
    ]

    class TokenAuth(AuthProvider):  # type: ignore[misc]
        """The page and Bokeh's WebSocket need the token (query on first load, then cookie)."""

        @property
        def get_user(self) -> Callable[[Any], str | None] | None:
            if token is None:
                return None

            def user(handler: Any) -> str | None:
                request = handler.request
                if not token_ok(request.headers, request.query_arguments, request.cookies, token):
                    return None
                # A WebSocket has no response headers to set a cookie in (Tornado raises):
                # only the page's own load sets it.
                if (
                    not isinstance(handler, WebSocketHandler)
                    and handler.get_query_argument("token", None)
                    and not handler.get_cookie(TOKEN_COOKIE)
                ):
                    handler.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="Strict")
                return "operator"

            return user

        @property
        def login_url(self) -> str | None:
            return None if token is None else "/denied"

    return routes, TokenAuth()


def install_gate(app: Any, hosts: HostAllowList, token: str | None) -> None:
    """Put :func:`hamlab.panel.guard.refusal` in front of every route of the Tornado
    application ``app`` (Bokeh's page, its static files and WebSocket, and the API): a
    refused request is answered from its headers, its body never read."""
    from tornado.routing import Matcher, Rule
    from tornado.web import RequestHandler, stream_request_body

    @stream_request_body
    class Refuse(RequestHandler):
        def initialize(self, status: int, message: str) -> None:
            self._status, self._message = status, message

        def check_xsrf_cookie(self) -> None:
            return

        def prepare(self) -> None:
            self.set_status(self._status)
            self.set_header("Cache-Control", "no-store")
            if self.request.path.startswith("/api/"):
                self.set_header("Content-Type", "application/json")
                self.finish(json.dumps({"error": self._message}))
            else:
                self.set_header("Content-Type", "text/plain; charset=utf-8")
                self.finish(f"hamlab panel: {self._message}\n")

        def data_received(self, chunk: bytes) -> None:
            return

    class Gate(Matcher):
        def match(self, request: Any) -> dict[str, Any] | None:
            why = refusal(request, hosts, token)
            if why is None:
                return None  # on to the application's own routes
            return {"target_kwargs": {"status": why[0], "message": why[1]}}

    router = app.default_router
    router.rules.insert(0, router.process_rule(Rule(Gate(), Refuse)))


class PanelServer:
    """The server on its own Tornado loop in a thread: ``start()``, ``url``, ``stop()``.

    ``allow_hosts``: host names the panel answers to besides ``localhost``, ``127.0.0.1``,
    ``::1`` and ``host`` (``hamlab panel --allow-host``)."""

    def __init__(
        self,
        panel: Panel,
        host: str = "127.0.0.1",
        port: int = 8050,
        token: str | None = None,
        allow_hosts: Iterable[str] = (),
    ):
        self.panel = panel
        self.host = host
        self.port = port
        self.token = token
        self.hosts = HostAllowList(host, allow_hosts)
        self.hub = Hub(panel)
        self._loop: Any = None
        self._server: Any = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="hamlab-panel-server", daemon=True)

    @property
    def url(self) -> str:
        query = f"?token={self.token}" if self.token else ""
        return f"http://{netloc(self.host, self.port)}/{query}"

    def start(self) -> PanelServer:
        require_bokeh()
        self._thread.start()
        self._ready.wait(60.0)
        if self._error is not None:
            raise self._error
        return self

    def _main(self) -> None:
        from bokeh.application import Application
        from bokeh.application.handlers.function import FunctionHandler
        from bokeh.server.server import BaseServer
        from bokeh.server.tornado import BokehTornado
        from bokeh.server.util import bind_sockets
        from tornado.httpserver import HTTPServer
        from tornado.ioloop import IOLoop, PeriodicCallback

        from hamlab.panel.page import build_page

        asyncio.set_event_loop(asyncio.new_event_loop())
        loop = IOLoop.current()
        self._loop = loop
        try:
            try:
                sockets, port = bind_sockets(self.host, self.port)
            except OSError as exc:
                self._error = ConfigError(f"--host {self.host} --port {self.port}: cannot listen ({exc})")
                return
            self.port = int(port)  # the bound one (port 0: an ephemeral port)
            routes, auth = make_application(self.panel, self.hub, self.token, self.hosts)
            app = Application(FunctionHandler(lambda doc: build_page(doc, self.panel, self.hub, self.token)))
            # Built here rather than by bokeh's Server: its origin list cannot hold an IPv6
            # address ("[::1]:PORT"), and the gate goes in front of its routes.
            tornado_app = BokehTornado(
                {"/": app},
                absolute_url=f"http://{netloc(self.host, self.port)}/",
                extra_websocket_origins=self.hosts.origins(self.port),
                extra_patterns=routes,
                auth_provider=auth,
                websocket_max_message_size_bytes=BOKEH_MESSAGE_BYTES,
                # a closed tab's session goes within about a second (the 2-s-gone policy)
                check_unused_sessions_milliseconds=500,
                unused_session_lifetime_milliseconds=1000,
                keep_alive_milliseconds=1000,
                log_function=_log_request,
            )
            install_gate(tornado_app, self.hosts, self.token)
            http = HTTPServer(tornado_app, max_body_size=MAX_BODY_BYTES, xheaders=False)
            http.add_sockets(sockets)
            server = BaseServer(loop, tornado_app, http)
            server.start()
            self._server = server
            ticker = PeriodicCallback(self.hub.tick, TICK_S * 1e3)
            ticker.start()
            self._ready.set()
            loop.start()
            ticker.stop()
            server.stop()
            server.unlisten()
        except BaseException as exc:
            self._error = exc
        finally:
            self._ready.set()
            loop.close(all_fds=True)

    def stop(self) -> None:
        loop = self._loop
        if loop is not None and self._thread.is_alive():
            loop.add_callback(loop.stop)
        if self._thread.is_alive():
            self._thread.join(30.0)
