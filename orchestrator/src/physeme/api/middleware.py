"""ASGI middleware of the REST service: the request-body size limit."""

from __future__ import annotations

import json

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from physeme.api.errors import error_body

_NO_BODY_METHODS = frozenset({"GET", "HEAD", "OPTIONS", "DELETE"})
#: A refused body up to this many times the limit is read to its end before the 413.
DRAIN_FACTOR = 16


async def _send_error(send: Send, status: int, code: str, message: str) -> None:
    body = json.dumps(error_body(code, message)).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class BodySizeLimitMiddleware:
    """Answers 413 to a request whose body is larger than ``max_bytes``.

    A declared ``Content-Length`` over the limit is refused before a byte is read. A body
    without one (chunked) is read up to the limit and then refused, so no handler ever
    buffers more than ``max_bytes``; a body within the limit is replayed to the app.
    """

    def __init__(self, app: ASGIApp, *, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length: str | None = None
        chunked = False
        for name, value in scope["headers"]:
            if name == b"content-length":
                length = value.decode("latin-1")
            elif name == b"transfer-encoding":
                chunked = True
        if length is not None:
            if not length.isdigit():
                await _send_error(send, 400, "bad_request", "malformed Content-Length header")
                return
            if int(length) > self.max_bytes:
                await self._refuse(receive, send, int(length))
                return
        if scope["method"] in _NO_BODY_METHODS and length is None and not chunked:
            await self.app(scope, receive, send)
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._refuse(receive, send, None, more=message.get("more_body", False))
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(
        self, receive: Receive, send: Send, declared: int | None, *, more: bool = True
    ) -> None:
        """Answers 413, after reading (and dropping) a body of modest size.

        Closing the connection on a client still sending makes its TCP stack reset the
        connection, and the client may never read the 413; so a body up to
        :data:`DRAIN_FACTOR` times the limit is read to its end first (as a proxy's
        lingering close would), and only a larger one is cut off.
        """
        budget = self.max_bytes * DRAIN_FACTOR
        if more and (declared is None or declared <= budget):
            drained = 0
            while drained <= budget:
                message = await receive()
                if message["type"] != "http.request":
                    return
                drained += len(message.get("body", b""))
                if not message.get("more_body", False):
                    break
        await _send_error(
            send, 413, "payload_too_large", f"request body larger than {self.max_bytes} bytes"
        )
