"""Bounds on every request before the application sees it: an ASGI middleware on the body's size and pace.

:class:`BodyLimit` wraps the whole application, outside FastAPI's routing and authentication: a body
declared (``Content-Length``) over its route's limit is answered 413 before a byte of it is read; a body
that grows past the limit as it streams is cut off at that byte and answered 413; one whose next chunk does
not come within ``idle_s``, or that arrives slower than ``min_rate`` bytes a second on average after
``idle_s``, is answered 408. Each answer is JSON, ``{"detail": "..."}``, as every refusal of the API is.

A capture upload (``POST /api/v1/captures``) may be as large as ``--max-upload-mb``; every other body is a JSON
request of a few hundred bytes and may be at most :data:`JSON_BODY_BYTES`: it is read here, whole, and handed
to the application once it is in (so that a refusal is this module's, not the JSON parser's), while an upload
streams through to its route.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

JSON_BODY_BYTES = 1 << 20
"""The largest body of any route but the capture upload (1 MiB: a job request is a few hundred bytes)."""

IDLE_S = 30.0
"""How long a body may pause between two chunks (s)."""

MIN_RATE = 16 * 1024
"""The slowest average pace a body may keep after its first :data:`IDLE_S` seconds (bytes a second)."""


MAX_DETAIL = 2000
"""The longest message an answer or a job's error carries (characters): one that quotes a huge input is cut."""


def clip(text: str, limit: int = MAX_DETAIL) -> str:
    """``text``, cut to ``limit`` characters with a note of how much was left out."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text) - limit:,} more characters)"


class BodyRefused(Exception):
    """A body cut off: its answer's status and message."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status, self.detail = status, detail


async def answer(send: Send, status: int, detail: str, headers: tuple[tuple[bytes, bytes], ...] = ()) -> None:
    """A JSON refusal ``{"detail": detail}`` with ``status``, the connection closed after it."""
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close"), *headers]})
    await send({"type": "http.response.body", "body": body})


class BodyLimit:
    """The middleware: ``upload_bytes`` for the routes in ``uploads`` (``(method, path)``), :data:`JSON_BODY_BYTES`
    for the rest; ``idle_s`` and ``min_rate`` for every body."""

    def __init__(self, app: ASGIApp, *, upload_bytes: int, uploads: tuple[tuple[str, str], ...],
                 json_bytes: int = JSON_BODY_BYTES, idle_s: float = IDLE_S, min_rate: float = MIN_RATE) -> None:
        self.app, self.upload_bytes, self.uploads = app, int(upload_bytes), uploads
        self.json_bytes, self.idle_s, self.min_rate = int(json_bytes), float(idle_s), float(min_rate)

    def limit_of(self, scope: Scope) -> tuple[int, str, bool]:
        """The largest body of the request ``scope``, what sets it (for the message), and whether it streams
        through to its route (an upload) rather than being read here."""
        path = scope.get("path", "")
        root = scope.get("root_path", "")
        if root and path.startswith(root):
            path = path[len(root):]
        if (scope.get("method", ""), path.rstrip("/")) in self.uploads:
            return self.upload_bytes, "the server's --max-upload-mb", True
        return self.json_bytes, "a JSON request's limit", False

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """The ASGI application: the wrapped one, behind the body's bounds."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit, what, streamed = self.limit_of(scope)
        declared = dict(scope.get("headers", ())).get(b"content-length", b"")
        if declared.isdigit() and int(declared) > limit:
            await answer(send, 413, f"the body ({int(declared):,} bytes) is over the limit of {limit:,} bytes "
                                    f"({what})")
            return
        started = time.monotonic()
        received = 0
        answered = False

        async def bounded() -> Message:
            nonlocal received
            elapsed = time.monotonic() - started
            try:
                message = await asyncio.wait_for(receive(), timeout=self.idle_s)
            except TimeoutError:
                raise BodyRefused(408, f"the body paused for more than {self.idle_s:g} s after {received:,} "
                                       "bytes: send it at once") from None
            if message.get("type") == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyRefused(413, f"the body is over the limit of {limit:,} bytes ({what})")
                elapsed = time.monotonic() - started
                if elapsed > self.idle_s and message.get("more_body") and received < self.min_rate * elapsed:
                    raise BodyRefused(408, f"the body came at {received / elapsed:,.0f} bytes/s, under the "
                                           f"{self.min_rate:,.0f} a server waits for")
            return message

        async def tracked(message: Message) -> None:
            nonlocal answered
            if message["type"] == "http.response.start":
                answered = True
            await send(message)

        try:
            if not streamed:                 # read here, whole, before the application parses or authenticates
                chunks, more = [], True
                while more:
                    message = await bounded()
                    if message["type"] != "http.request":
                        return               # the client went away
                    chunks.append(message.get("body", b""))
                    more = bool(message.get("more_body"))
                replayed = False

                async def replay() -> Message:
                    nonlocal replayed
                    if not replayed:
                        replayed = True
                        return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
                    return await receive()

                await self.app(scope, replay, tracked)
            else:
                await self.app(scope, bounded, tracked)
        except BodyRefused as exc:
            if answered:            # the answer is under way: nothing more can be said on this connection
                return
            await answer(send, exc.status, exc.detail)


class HostCheck:
    """The middleware that answers only requests whose ``Host`` header names one of ``allowed`` (its port left
    aside): a page of another site whose name is rebound to a loopback address reaches no loopback server.
    Others get 400 with the reason, as JSON."""

    LOOPBACK = ("localhost", "127.0.0.1", "[::1]")
    """Always answered: a rebinding page reaches a server under its own name, never under these, and a health
    check or a Prometheus scrape on the host itself uses them."""

    def __init__(self, app: ASGIApp, *, allowed: tuple[str, ...]) -> None:
        self.app, self.allowed = app, {h.lower() for h in allowed} | set(self.LOOPBACK)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """The ASGI application: the wrapped one, for an allowed host."""
        if scope["type"] == "http":
            host = dict(scope.get("headers", ())).get(b"host", b"").decode("latin-1").lower()
            name = host[: host.rindex("]") + 1] if host.startswith("[") and "]" in host else host.split(":")[0]
            if name not in self.allowed:
                shown = host if len(host) <= 60 else host[:57] + "..."
                await answer(send, 400, f"the Host header {shown!r} is not one this server answers (it answers "
                                        f"{', '.join(sorted(self.allowed))}: calib serve --allowed-host)")
                return
        await self.app(scope, receive, send)


__all__ = ["MAX_DETAIL", "BodyLimit", "BodyRefused", "HostCheck", "IDLE_S", "JSON_BODY_BYTES", "MIN_RATE", "answer",
           "clip"]
