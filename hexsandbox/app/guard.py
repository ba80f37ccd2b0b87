"""Who may drive the sandbox: the page's own origin, this server's host names, and (beyond loopback) the
token printed in the URL. One :class:`Access` policy is checked in two places:

- the FastAPI app (the page, ``/api``, ``/docs``) through :class:`AccessMiddleware`, an ASGI middleware
  that also caps the request body (413);
- viser's HTTP + websocket server (the scene and its panel) through :func:`guarded_viser`, which wraps
  the ``process_request`` hook that viser 1.1.1 passes to ``websockets.asyncio.server.serve`` (in
  ``viser/infra/_infra.py``): the hook sees every HTTP request and every websocket handshake
  before viser does, and a refusal is answered there, so a refused client never becomes a viser client.

The rules, for every request on either port:

1. ``Host`` must name this server: a loopback name (``127.0.0.1``, ``localhost``, ``::1``), the bound
   address, or a name given with ``--allow-host``; beyond loopback, any IP literal as well (an IP
   address cannot be re-bound by DNS). This stops DNS rebinding (a page on ``evil.example`` whose name
   now resolves to 127.0.0.1).
2. ``Origin``, when present (browsers send it on websockets and on every non-GET request), must be
   ``http(s)://HOST:PORT`` with an allowed HOST and PORT one of this server's two ports. ``null`` is
   refused. This stops any other web page from driving the panel or the API.
3. A state-changing request (POST, PUT, PATCH, DELETE) from a browser (it carries ``Origin`` or
   ``Sec-Fetch-Site``) needs a JSON body or the ``X-Hexsandbox-Csrf`` header: neither can be sent by a
   plain HTML form or a no-CORS fetch, and the API answers no CORS preflight. Scripts (curl,
   httpx) send neither header and are not browsers: they only need rule 4.
4. With a token (always, when bound beyond loopback): ``?token=``, ``Authorization: Bearer``,
   ``X-Hexsandbox-Token`` or the ``hexsandbox_token`` cookie, which the page sets when opened with
   ``?token=`` (cookies are per host, not per port, so the framed scene gets it too).

This module imports FastAPI's Starlette types and viser's infra only inside functions that need them.
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import json
import secrets
import threading
import types
from collections.abc import Awaitable, Callable, Iterator, Mapping
from dataclasses import dataclass, field
from http.cookies import SimpleCookie
from typing import Any
from urllib.parse import parse_qs, urlsplit

LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})
LOOPBACK_BINDS = frozenset({"127.0.0.1", "localhost", "::1"})
TOKEN_COOKIE = "hexsandbox_token"
TOKEN_HEADER = "x-hexsandbox-token"
CSRF_HEADER = "x-hexsandbox-csrf"  # any value: a header a foreign page cannot send without a preflight
MAX_BODY = 2 * 1024 * 1024  # largest request body the API reads [bytes]
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def new_token() -> str:
    return secrets.token_urlsafe(24)


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the server on this machine."""
    if host in LOOPBACK_BINDS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def split_host(value: str) -> tuple[str, int | None]:
    """``Host`` header → (lower-case host without brackets or trailing dot, port or None)."""
    value = value.strip().lower()
    if value.startswith("["):  # [::1]:8080
        end = value.find("]")
        host, rest = value[1:end], value[end + 1 :]
        port = rest[1:] if rest.startswith(":") else ""
    elif value.count(":") == 1:
        host, port = value.split(":")
    else:
        host, port = value, ""
    if port and not port.isdigit():
        raise ValueError(f"bad port {port!r}")
    return host.rstrip("."), int(port) if port else None


@dataclass
class Access:
    """The access policy of one server (both ports). ``ports`` is filled in once both are bound."""

    hosts: frozenset[str] = LOOPBACK_NAMES
    token: str | None = None
    remote: bool = False  # bound beyond loopback: IP literals are allowed hosts
    ports: set[int] = field(default_factory=set)

    @classmethod
    def for_bind(cls, bind: str, extra_hosts: tuple[str, ...] = (), token: str | None = None) -> Access:
        remote = not is_loopback(bind)
        hosts = set(LOOPBACK_NAMES) | {h.lower().strip("[]").rstrip(".") for h in extra_hosts}
        if bind not in ("", "0.0.0.0", "::"):
            hosts.add(bind.lower().strip("[]"))
        if remote and token is None:
            token = new_token()
        return cls(frozenset(hosts), token, remote)

    def host_ok(self, host: str) -> bool:
        return host in self.hosts or (self.remote and _is_ip(host))

    def check(
        self, method: str, headers: Mapping[str, str], query: str, websocket: bool = False
    ) -> tuple[int, str] | None:
        """None if the request may go on, else (HTTP status, reason naming the header)."""
        try:
            host, _ = split_host(headers.get("host", ""))
        except ValueError:
            host = ""
        if not host or not self.host_ok(host):
            return 403, f"host: {headers.get('host', '')[:100]!r} is not a name of this server"
        origin = headers.get("origin")
        if origin is not None and not self.origin_ok(origin):
            return 403, f"origin: {origin[:100]!r} may not use this server (only its own page may)"
        browser = origin is not None or "sec-fetch-site" in headers
        if headers.get("sec-fetch-site") == "cross-site":
            return 403, "sec-fetch-site: cross-site requests are refused"
        if self.token is not None and not self.token_ok(headers, query):
            return 401, "token: missing or wrong (open the URL with ?token= that the server printed)"
        if not websocket and browser and method in STATE_CHANGING:
            ctype = headers.get("content-type", "").split(";")[0].strip().lower()
            if ctype != "application/json" and CSRF_HEADER not in headers and TOKEN_HEADER not in headers:
                return 403, f"content-type: {method} from a page needs a JSON body or a {CSRF_HEADER} header"
        return None

    def origin_ok(self, origin: str) -> bool:
        try:
            u = urlsplit(origin)
            port = u.port or {"http": 80, "https": 443}.get(u.scheme)
        except ValueError:
            return False
        host = (u.hostname or "").rstrip(".")
        return u.scheme in ("http", "https") and self.host_ok(host) and port in self.ports

    def token_ok(self, headers: Mapping[str, str], query: str) -> bool:
        assert self.token is not None
        offered = [*parse_qs(query).get("token", [])]
        auth = headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            offered.append(auth[7:].strip())
        if TOKEN_HEADER in headers:
            offered.append(headers[TOKEN_HEADER])
        cookie = SimpleCookie()
        with contextlib.suppress(Exception):
            cookie.load(headers.get("cookie", ""))
        if TOKEN_COOKIE in cookie:
            offered.append(cookie[TOKEN_COOKIE].value)
        return any(hmac.compare_digest(t.encode(), self.token.encode()) for t in offered)

    def frame_ancestors(self) -> str:
        """CSP ``frame-ancestors`` value: only this server's own pages may frame the scene. IPv6
        literals are left out: CSP's host-source grammar has none, and Chromium logs each one as an
        error and ignores it, so a page opened at ``http://[::1]:PORT`` cannot frame the scene
        either way (open 127.0.0.1 or localhost)."""
        names = sorted(h for h in self.hosts if ":" not in h)
        srcs = [f"http://{h}:{p}" for h in names for p in sorted(self.ports)]
        return "frame-ancestors 'self' " + " ".join(srcs) + (" http: https:" if self.remote else "")


# --- FastAPI / Starlette ----------------------------------------------------------------------------

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]


class AccessMiddleware:
    """ASGI middleware: :meth:`Access.check` on every request, and a body cap of ``max_body`` bytes
    (413, read before the app sees any of it). A refusal is a JSON ``{"detail": ...}``."""

    def __init__(self, app: Callable[..., Awaitable[None]], access: Access, max_body: int = MAX_BODY) -> None:
        self.app, self.access, self.max_body = app, access, max_body

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        refusal = self.access.check(
            scope.get("method", "GET"), headers, scope.get("query_string", b"").decode("latin-1"),
            websocket=scope["type"] == "websocket",
        )  # fmt: skip
        if refusal is not None:
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})
                return
            await _json(send, refusal[0], refusal[1])
            return
        if scope["type"] == "http" and scope.get("method") in STATE_CHANGING:
            length = headers.get("content-length")
            if length is not None and (not length.isdigit() or int(length) > self.max_body):
                await _json(send, 413, f"body: larger than the limit of {self.max_body} bytes")
                return
            chunks, size = [], 0
            while True:
                message = await receive()
                if message["type"] == "http.disconnect":
                    return
                chunk = message.get("body", b"")
                size += len(chunk)
                if size > self.max_body:
                    await _json(send, 413, f"body: larger than the limit of {self.max_body} bytes")
                    return
                chunks.append(chunk)
                if not message.get("more_body", False):
                    break
            body = b"".join(chunks)
            done = False

            async def replay() -> dict[str, Any]:
                nonlocal done
                if not done:
                    done = True
                    return {"type": "http.request", "body": body, "more_body": False}
                return await receive()

            await self.app(scope, replay, send)
            return
        await self.app(scope, receive, send)


async def _json(send: Send, status: int, detail: str) -> None:
    payload = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(payload)).encode())]})  # fmt: skip
    await send({"type": "http.response.body", "body": payload})


# --- viser ------------------------------------------------------------------------------------------

_viser_lock = threading.Lock()


class _Namespace(types.SimpleNamespace):
    """A stand-in module: its own attributes first, then those of ``_target``."""

    def __init__(self, target: Any, **own: Any) -> None:
        super().__init__(_target=target, **own)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._target, name)


@contextlib.contextmanager
def guarded_viser(access: Access) -> Iterator[None]:
    """While a ``viser.ViserServer`` is built inside this block, its websocket server gets ``access``.

    viser 1.1.1 calls ``websockets.asyncio.server.serve(..., process_request=viser_http_server)`` on
    its own thread, and ``ViserServer()`` returns only once that server listens. Inside the block the
    name ``websockets`` in ``viser.infra._infra`` is a stand-in whose ``asyncio.server.serve`` wraps
    ``process_request`` with :meth:`Access.check` (and adds a ``frame-ancestors`` policy to the page);
    the real module is put back on exit. Servers built outside the block are not touched. If no server
    was started through the stand-in (a viser that works otherwise), it raises rather than run open."""
    import websockets
    import websockets.asyncio.server
    from viser.infra import _infra

    real_serve = websockets.asyncio.server.serve
    served: list[bool] = []

    def serve(*args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        served.append(True)
        def guarded(connection: Any, request: Any) -> Any:
            headers = {k.lower(): v for k, v in request.headers.raw_items()}
            query = urlsplit(request.path).query
            websocket = headers.get("upgrade", "").lower() == "websocket"
            refusal = access.check("GET", headers, query, websocket=websocket)
            if refusal is not None:
                status, reason = refusal
                return connection.respond(status, reason + "\n")
            response = process_request(connection, request) if process_request is not None else None
            if response is not None and access.ports:
                response.headers["Content-Security-Policy"] = access.frame_ancestors()
            return response

        return real_serve(*args, process_request=guarded, **kwargs)

    stand_in = _Namespace(
        websockets, asyncio=_Namespace(websockets.asyncio, server=_Namespace(websockets.asyncio.server,
                                                                            serve=serve)),
    )  # fmt: skip
    with _viser_lock:
        _infra.websockets = stand_in  # type: ignore[attr-defined]
        try:
            yield
        finally:
            _infra.websockets = websockets  # type: ignore[attr-defined]
    if not served:  # another viser than 1.1.1 starts its server some other way: refuse to run unguarded
        raise RuntimeError("guarded_viser: viser's websocket server did not start through the guard")
