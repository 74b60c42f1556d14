"""What every request to the panel must pass, before any handler runs: the checks of a
live API that is an attack surface (Jupyter's set).

* **Host**: only the names the panel was bound to (``localhost``, ``127.0.0.1``, ``::1``,
  the ``--host`` address and each ``--allow-host NAME``), or an IP address that cannot be
  rebound (a loopback address, or any address when bound to all of them). A web page that
  rebinds its own name to 127.0.0.1 sends its own name as ``Host``: refused (403), on
  every route, the page's and Bokeh's WebSocket included (DNS rebinding).
* **Origin**: a request that carries one must come from the page it is sent to (``Origin``
  names the same host and port as ``Host``): another site's page is refused (403).
* **Token**, when the panel has one (bound beyond localhost): in ``X-Hamlab-Token``,
  ``?token=`` or the page's cookie, compared in constant time (401 without).
* **Bodies** of at most :data:`MAX_BODY_BYTES` (413 beyond, answered from the headers
  before the body is read), JSON objects nested at most :data:`MAX_JSON_DEPTH` deep (400).

This module needs no web library: the server applies it to Tornado's requests.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
from collections.abc import Iterable
from typing import Any
from urllib.parse import urlsplit

from hamlab.errors import ConfigError

#: Every body the API takes is a small JSON object; a few kB hold any of them.
MAX_BODY_BYTES = 8192
#: The API's WebSocket takes small commands only (``{"type": "estop"}``).
MAX_MESSAGE_BYTES = 4096
#: Deepest nesting of a JSON body (the API's deepest is 2: ``{"reference": {...}}``).
MAX_JSON_DEPTH = 8
#: The cookie the page's first request sets when a token is required.
TOKEN_COOKIE = "hamlab_token"
#: The names a local panel answers to (and, with the bound address, the default allow-list).
LOCAL_NAMES = ("localhost", "127.0.0.1", "::1")
_ANY_ADDRESS = ("", "0.0.0.0", "::")


def host_name(host: str) -> str:
    """The name in a ``Host`` header, without port or brackets, lower case:

    >>> host_name("[::1]:8050"), host_name("LocalHost.:80"), host_name("10.0.0.2")
    ('::1', 'localhost', '10.0.0.2')
    """
    h = host.strip()
    if h.startswith("["):
        end = h.find("]")
        name = h[1:end] if end > 0 else ""
    elif h.count(":") == 1:
        name = h.split(":", 1)[0]
    else:
        name = h  # a name, or an IPv6 address without brackets (and so without a port)
    return name.lower().rstrip(".")


def netloc(name: str, port: int) -> str:
    """``name:port``, with an IPv6 address in brackets (as a browser writes it)."""
    return f"[{name}]:{port}" if ":" in name else f"{name}:{port}"


class HostAllowList:
    """The host names a panel bound to ``bound`` answers to (see the module docstring)."""

    def __init__(self, bound: str, names: Iterable[str] = ()) -> None:
        self.bound = bound
        self.any_address = bound in _ANY_ADDRESS
        extra = [host_name(n) for n in names]
        bad = [n for n in extra if not n or any(c in n for c in "/@ \t")]
        if bad:
            raise ConfigError(f"--allow-host {bad[0]!r}: expected a host name or an address")
        self.names = {host_name(n) for n in (*LOCAL_NAMES, bound) if host_name(n)} | set(extra)

    def allows(self, host: str) -> bool:
        name = host_name(host)
        if not name:
            return False
        if name in self.names:
            return True
        try:
            address = ipaddress.ip_address(name)
        except ValueError:
            return False  # a name nobody allowed: what a rebinding page sends
        return address.is_loopback or self.any_address  # an address is not rebound

    def origins(self, port: int) -> list[str]:
        """The page's origins (``host:port``) Bokeh's own WebSocket check may allow."""
        if self.any_address:
            return ["*"]  # any address may be the page's: the Host check above decides
        return sorted(netloc(n, port) for n in self.names)


def token_ok(headers: Any, query: dict[str, list[bytes]], cookies: Any, token: str | None) -> bool:
    """The token, from the header, the query or the cookie, compared in constant time."""
    if token is None:
        return True
    given = headers.get("X-Hamlab-Token") or ""
    if not given and query.get("token"):
        given = query["token"][0].decode("utf-8", "replace")
    if not given and TOKEN_COOKIE in cookies:
        given = cookies[TOKEN_COOKIE].value
    return hmac.compare_digest(given.encode(), token.encode())


def refusal(request: Any, hosts: HostAllowList, token: str | None) -> tuple[int, str] | None:
    """Why ``request`` (Tornado's ``HTTPServerRequest``) is refused, or None."""
    host = request.host or ""
    if not hosts.allows(host):
        return 403, (
            f"Host {host_name(host)!r} is not a name this panel serves "
            "(`hamlab panel --allow-host NAME` adds one)"
        )
    origin = request.headers.get("Origin")
    if origin is not None and urlsplit(origin).netloc.lower() != host.lower():
        return 403, f"requests from another site ({origin[:100]}) are refused"
    if not token_ok(request.headers, request.query_arguments, request.cookies, token):
        return 401, "this panel needs its token (the URL printed by `hamlab panel`)"
    return None


def _depth(value: Any) -> int:
    """How deep ``value`` nests lists and objects (without recursion)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict | list):
            deepest = max(deepest, d)
            if d <= MAX_JSON_DEPTH:
                stack.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def parse_body(raw: bytes) -> dict[str, Any]:
    """A request body as a JSON object, or a one-line :class:`ConfigError` (400)."""
    if not raw:
        return {}
    if len(raw) > MAX_BODY_BYTES:
        raise ConfigError(f"body: {len(raw)} bytes; at most {MAX_BODY_BYTES}")
    try:
        data = json.loads(raw)  # NaN and Infinity pass here: each field's check names them
    except RecursionError:
        raise ConfigError(f"body: nested deeper than {MAX_JSON_DEPTH} levels") from None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        raise ConfigError(f"body: not valid JSON ({str(exc).splitlines()[0]})") from None
    if _depth(data) > MAX_JSON_DEPTH:
        raise ConfigError(f"body: nested deeper than {MAX_JSON_DEPTH} levels")
    if not isinstance(data, dict):
        raise ConfigError("body: expected a JSON object")
    return data
