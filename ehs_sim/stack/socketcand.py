"""A socketcand-style server: a python-can ``virtual`` bus served on 127.0.0.1 over TCP.

socketcand (github.com/linux-can/socketcand) serves a CAN interface over TCP in ASCII frames;
python-can's ``socketcand`` interface is its client. This is the subset that client speaks
(the *raw mode*): the server greets ``< hi >``, the client sends ``< open CHANNEL >`` and
``< rawmode >`` (each answered ``< ok >``), then every frame on the bus goes to the client as
``< frame ID SECONDS.MICROS DATA >`` (ID three hex digits, or eight for an extended one; DATA
hex, none for an empty frame) and each ``< send ID LEN B0 B1 ... >`` of the client goes on the
bus. Each client gets its own end of the bus and sees every other client's frames, as on a
wire. Periodic sending is the client's own (python-can's software cyclic tasks), so a
CANopen master's ``pdo.start()`` works, which python-can-remote 0.3.0's remote cyclic task
breaks (``super(self)`` in its ``modify_data``).

Loopback only: the server binds 127.0.0.1, never another interface, and sends no discovery
beacon. A master connects with ``can.Bus(interface="socketcand", host="127.0.0.1", port=P,
channel=CHANNEL)`` (``canopen.Network().connect(...)`` takes the same keywords).
"""

from __future__ import annotations

import socket
import socketserver
import threading
import time
from typing import Any

import can

__all__ = ["SocketcandServer", "format_frame", "parse_send"]

#: After ``< ok >`` to ``< rawmode >``, frames wait this long [s]: python-can's client reads
#: that answer with one ``recv`` and compares it whole, so a frame in the same segment fails
#: its handshake.
HANDSHAKE_GAP_S = 0.05
#: How long a client's bus thread waits for a frame before it looks again (bounds a close) [s].
POLL_S = 0.1


def format_frame(msg: can.Message) -> str:
    """A bus frame as socketcand sends it to a client in raw mode."""
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    stamp = msg.timestamp or time.time()
    return f"< frame {ident} {stamp:.6f} {bytes(msg.data).hex().upper()} >"


def parse_send(command: str) -> can.Message | None:
    """A client's ``< send ID LEN B0 ... >`` as a message (None: not a valid send)."""
    parts = command.strip("<> ").split()
    if len(parts) < 3 or parts[0] != "send":
        return None
    try:
        ident, length = int(parts[1], 16), int(parts[2], 16)
        data = bytes(int(b, 16) for b in parts[3 : 3 + length])
    except ValueError:
        return None
    if len(data) != length or length > 8 or ident > 0x1FFFFFFF:
        return None
    return can.Message(arbitration_id=ident, data=data, is_extended_id=len(parts[1]) > 3)


class _Client(socketserver.BaseRequestHandler):
    """One client: the handshake, then frames both ways until either side closes."""

    server: SocketcandServer

    def handle(self) -> None:
        sock: socket.socket = self.request
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(POLL_S)
        sock.sendall(b"< hi >")
        pending = ""
        for expected in ("open", "rawmode"):
            command, pending = self._command(sock, pending)
            if command is None or command.strip("<> ").split()[:1] != [expected]:
                sock.sendall(b"< error unexpected command >")
                return
            if expected == "open":
                bus = can.Bus(interface="virtual", channel=self.server.channel)
            sock.sendall(b"< ok >")
        self.server.track(sock, +1)
        done = threading.Event()
        forward = threading.Thread(target=self._to_client, args=(sock, bus, done), daemon=True)
        try:
            time.sleep(HANDSHAKE_GAP_S)
            forward.start()
            self._from_client(sock, bus, pending)
        finally:
            done.set()
            if forward.is_alive():
                forward.join()
            self.server.track(sock, -1)
            bus.shutdown()

    def _command(self, sock: socket.socket, pending: str) -> tuple[str | None, str]:
        """The next ``< ... >`` command and what follows it (None: closed or stopping)."""
        while ">" not in pending:
            if self.server.stopping.is_set():
                return None, pending
            try:
                chunk = sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return None, pending
            if not chunk:
                return None, pending
            pending += chunk.decode("ascii", "replace")
        end = pending.index(">") + 1
        start = pending.find("<")
        return pending[start:end] if 0 <= start < end else "", pending[end:]

    def _from_client(self, sock: socket.socket, bus: can.BusABC, pending: str) -> None:
        while True:
            command, pending = self._command(sock, pending)
            if command is None:
                return
            msg = parse_send(command)
            if msg is not None:
                bus.send(msg)

    def _to_client(self, sock: socket.socket, bus: can.BusABC, done: threading.Event) -> None:
        while not (done.is_set() or self.server.stopping.is_set()):
            msg = bus.recv(POLL_S)
            if msg is None or msg.is_error_frame:
                continue
            try:
                sock.sendall(format_frame(msg).encode("ascii"))
            except OSError:
                return


class SocketcandServer(socketserver.ThreadingTCPServer):
    """The ``virtual`` bus ``channel`` served on ``127.0.0.1:port`` (0 = any free port)."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, channel: str, port: int = 0) -> None:
        super().__init__(("127.0.0.1", port), _Client)
        self.channel = channel
        self.port = int(self.server_address[1])
        self.stopping = threading.Event()
        self.clients: set[Any] = set()
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self.serve_forever, args=(POLL_S,), daemon=True)

    def track(self, sock: socket.socket, change: int) -> None:
        with self.lock:
            (self.clients.add if change > 0 else self.clients.discard)(sock)

    def start(self) -> SocketcandServer:
        self.thread.start()
        return self

    def stop(self) -> None:
        self.stopping.set()
        self.shutdown()
        with self.lock:
            for sock in list(self.clients):
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
        self.server_close()
