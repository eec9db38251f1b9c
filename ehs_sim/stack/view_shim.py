"""The live view's WebSocket front door: every client of the Foxglove WebSocket protocol.

foxglove-sdk's server accepts only its own subprotocols (``foxglove.sdk.v1``, ``.v1.1``); a
client of the protocol's published subprotocol ``foxglove.websocket.v1`` (``FoxgloveClient``
of ``@foxglove/ws-protocol``, Lichtblick, older Foxglove Studio) gets HTTP 400. The messages
are the same protocol (the SDK's adds operations an older client ignores), so this shim only
translates the opening handshake (RFC 6455 section 4): a request offering none of the SDK's
subprotocols but ``foxglove.websocket.v1`` reaches the SDK's server offering
``foxglove.sdk.v1``, and the server's answer names ``foxglove.websocket.v1`` back to the
client (``Sec-WebSocket-Accept`` depends only on the key, so it stays valid). Every other
byte, both ways, is passed unchanged. It listens on the view's public port; the SDK's server
listens on an ephemeral loopback port behind it.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading

from ehs_control.core.errors import EhsError

__all__ = ["LEGACY_SUBPROTOCOL", "SDK_SUBPROTOCOLS", "SubprotocolShim", "translate_request"]

LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"
#: what foxglove-sdk's server accepts, the one the shim asks for first
SDK_SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.sdk.v1.1")
_HEADER = "sec-websocket-protocol"


def _offered(lines: list[str]) -> list[str]:
    """The subprotocols a request's ``Sec-WebSocket-Protocol`` headers offer, in order."""
    out: list[str] = []
    for line in lines:
        name, _, value = line.partition(":")
        if name.strip().lower() == _HEADER:
            out += [v.strip() for v in value.split(",") if v.strip()]
    return out


def translate_request(head: bytes) -> tuple[bytes, bool]:
    """``(request head to forward, translated)``: a handshake offering ``foxglove.websocket.v1``
    and none of :data:`SDK_SUBPROTOCOLS` asks for ``foxglove.sdk.v1`` instead; any other
    request is forwarded as it came."""
    lines = head.decode("latin-1").split("\r\n")
    offered = _offered(lines)
    if LEGACY_SUBPROTOCOL not in offered or any(p in offered for p in SDK_SUBPROTOCOLS):
        return head, False
    kept = [ln for ln in lines[:-2] if ln.partition(":")[0].strip().lower() != _HEADER]
    kept.append(f"Sec-WebSocket-Protocol: {SDK_SUBPROTOCOLS[0]}")
    return ("\r\n".join(kept) + "\r\n\r\n").encode("latin-1"), True


def translate_response(head: bytes) -> bytes:
    """The server's handshake answer with its chosen SDK subprotocol named as the legacy one."""
    lines = head.decode("latin-1").split("\r\n")
    out = []
    for ln in lines:
        if ln.partition(":")[0].strip().lower() == _HEADER:
            ln = f"Sec-WebSocket-Protocol: {LEGACY_SUBPROTOCOL}"
        out.append(ln)
    return "\r\n".join(out).encode("latin-1")


async def _read_head(reader: asyncio.StreamReader) -> bytes:
    """An HTTP head, through its blank line (at most the stream's limit, 64 KiB)."""
    return await reader.readuntil(b"\r\n\r\n")


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while data := await reader.read(65536):
            writer.write(data)
            await writer.drain()
    except (ConnectionError, asyncio.IncompleteReadError):
        pass
    finally:
        with contextlib.suppress(Exception):
            writer.close()


class SubprotocolShim:
    """The shim on ``host:port`` in front of the SDK's server on ``127.0.0.1:upstream``, in a
    thread of its own; :attr:`port` is the bound port (``port=0``: an ephemeral one)."""

    def __init__(self, host: str, port: int, upstream: int) -> None:
        self.upstream = upstream
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        try:
            self.server = asyncio.run_coroutine_threadsafe(
                asyncio.start_server(self._serve, host, port), self.loop
            ).result()
        except OSError as err:
            self.stop()
            raise EhsError(f"ehs view: cannot listen on {host}:{port}: {err.strerror}") from err
        self.port = int(self.server.sockets[0].getsockname()[1])

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head, translated = translate_request(await _read_head(reader))
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream)
            up_writer.write(head)
            answer = await _read_head(up_reader)
            writer.write(translate_response(answer) if translated else answer)
        except (OSError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
            writer.close()
            return
        await asyncio.gather(_pipe(reader, up_writer), _pipe(up_reader, writer))

    def stop(self) -> None:
        async def close() -> None:
            if getattr(self, "server", None) is not None:
                self.server.close()

        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(close(), self.loop).result(5)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)
