"""What the API checks before any route sees a request: who it is addressed to and from.

A web page the operator opens can make the browser send requests to the API on loopback:
with a DNS name of its own that resolves to 127.0.0.1 (DNS rebinding: the ``Host`` header is
the page's name), or cross-site (the ``Origin`` header is the page's). So:

* ``Host`` must name an allowed host (loopback names by default, ``COTRANSPORT_ALLOWED_HOSTS``
  otherwise): else 400;
* a state-changing request (POST) with an ``Origin`` must come from the API's own origin,
  the host and port the request is addressed to (its ``Host``): else 403. Browsers send
  ``Origin`` on every cross-origin POST (curl and the test clients none); another port of an
  allowed host is another origin too (any other server on loopback);
* a request body must be ``application/json``: else 415 (an HTML form can send only other
  types without asking the API first).
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from typing import Any
from urllib.parse import urlsplit

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
App = Callable[[Scope, Receive, Send], Awaitable[None]]

#: The names loopback goes by; the default allow-list.
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: The port a URL implies when it names none.
DEFAULT_PORTS = {"http": "80", "https": "443"}


def host_of(value: str) -> str:
    """The host of a ``Host`` header or URL authority, without port or IPv6 brackets."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1 : value.find("]")] if "]" in value else ""
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


def authority_of(value: str, scheme: str) -> tuple[str, str]:
    """(host, port) of a ``Host`` header or URL authority, the port ``scheme`` implies where
    it names none."""
    value = value.strip().lower()
    host = host_of(value)
    rest = value[value.find("]") + 1 :] if value.startswith("[") else value
    port = rest.rsplit(":", 1)[1] if rest.count(":") == 1 else ""
    return host, port or DEFAULT_PORTS.get(scheme, "")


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
        refusal = self._refusal(scope["method"], headers)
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

    def _refusal(self, method: str, headers: dict[str, str]) -> tuple[int, str] | None:
        host = host_of(headers.get("host", ""))
        if not self._allowed(host):
            return 400, f"host {host!r} is not served here (COTRANSPORT_ALLOWED_HOSTS)"
        if method in STATE_CHANGING and "origin" in headers:
            origin = headers["origin"]
            url = urlsplit(origin)
            # the API's scheme is the Origin's own: TLS, where there is any, ends before it
            own = authority_of(headers.get("host", ""), url.scheme)
            if origin == "null" or authority_of(url.netloc, url.scheme) != own:
                return 403, f"cross-origin request from {origin!r} refused"
        has_body = headers.get("content-length", "0") not in ("", "0") or (
            "transfer-encoding" in headers
        )
        media = headers.get("content-type", "").split(";")[0].strip().lower()
        if has_body and media != "application/json":
            return 415, "a request body must be application/json"
        return None
