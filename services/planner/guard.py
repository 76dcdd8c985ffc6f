"""What the API checks before any route sees a request: who it is addressed to and from.

A web page the operator opens can make the browser send requests to the API on loopback:
with a DNS name of its own that resolves to 127.0.0.1 (DNS rebinding: the ``Host`` header is
the page's name), or cross-site (the ``Origin`` header is the page's). So:

* ``Host`` must name an allowed host (loopback names by default, ``COTRANSPORT_ALLOWED_HOSTS``
  otherwise): else 400;
* a state-changing request (POST) with an ``Origin`` must come from the API's own origin,
  the scheme, host and port it was reached by: else 403 (browsers send ``Origin`` on every
  cross-site POST; curl and the test clients none). A page on another port of loopback is
  another site, and may not cancel runs;
* a request body must be ``application/json``: else 415 (an HTML form can send only other
  types without asking the API first);
* a body's objects name each member once (:class:`UniqueKeysRoute`): else 422, as on the bus
  (``json.loads`` alone keeps the last of two, another reader the first).
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, Coroutine, Iterable, MutableMapping
from typing import Any
from urllib.parse import urlsplit

from fastapi import Request, Response
from fastapi.routing import APIRoute

from cotransport.wire.messages import MemberTwiceError, unique_keys

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
App = Callable[[Scope, Receive, Send], Awaitable[None]]

#: The names loopback goes by; the default allow-list.
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: The port an origin without one has.
DEFAULT_PORTS = {"http": 80, "https": 443}


def host_of(value: str) -> str:
    """The host of a ``Host`` header or URL authority, without port or IPv6 brackets."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1 : value.find("]")] if "]" in value else ""
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


def origin_of(url: str) -> tuple[str, str, int] | None:
    """(scheme, host, port) of a URL or ``Origin`` header, the default port made explicit;
    None if it has none (``null``) or a malformed port."""
    try:
        parts = urlsplit(url.strip())
        port = parts.port or DEFAULT_PORTS.get(parts.scheme)
    except ValueError:
        return None
    if not parts.hostname or port is None:
        return None
    return parts.scheme, parts.hostname, port


class RequestGuard:
    """ASGI middleware: the checks of the module docstring, before the app."""

    def __init__(self, app: App, allowed_hosts: Iterable[str]) -> None:
        self.app = app
        self.allowed = {host_of(h) for h in allowed_hosts}
        self.any_host = "*" in self.allowed

    def _allowed(self, host: str) -> bool:
        return self.any_host or host in self.allowed

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1"): v.decode("latin-1") for k, v in scope["headers"]}
        refusal = self._refusal(scope["method"], headers, scope.get("scheme", "http"))
        if refusal is None:
            await self.app(scope, receive, send)
            return
        code, detail = refusal
        body = json.dumps({"detail": detail}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": code,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})

    def _refusal(self, method: str, headers: dict[str, str], scheme: str) -> tuple[int, str] | None:
        host = host_of(headers.get("host", ""))
        if not self._allowed(host):
            return 400, f"host {host!r} is not served here (COTRANSPORT_ALLOWED_HOSTS)"
        if method in STATE_CHANGING and "origin" in headers:
            origin = headers["origin"]
            own = origin_of(f"{scheme}://{headers.get('host', '')}")
            if own is None or origin_of(origin) != own:
                return 403, f"cross-origin request from {origin!r} refused"
        has_body = headers.get("content-length", "0") not in ("", "0") or (
            "transfer-encoding" in headers
        )
        media = headers.get("content-type", "").split(";")[0].strip().lower()
        if has_body and media != "application/json":
            return 415, "a request body must be application/json"
        return None


class UniqueKeysRequest(Request):
    """A request whose JSON body is read with each object's member names once."""

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            try:
                self._json = json.loads(body, object_pairs_hook=unique_keys)
            except MemberTwiceError as exc:  # answered as any malformed body is (422)
                raise json.JSONDecodeError(str(exc), body.decode("utf-8", "replace"), 0) from None
        return self._json


class UniqueKeysRoute(APIRoute):
    """A route whose body is a :class:`UniqueKeysRequest`'s."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def unique_keys_handler(request: Request) -> Response:
            return await handler(UniqueKeysRequest(request.scope, request.receive))

        return unique_keys_handler
