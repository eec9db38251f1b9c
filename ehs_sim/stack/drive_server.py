"""``ehs drive-sim``: the simulated CiA 402 pump drive as a process of its own.

The drive (:class:`ehs_sim.drivers.cia402_drive.SimulatedCia402Drive`) sits on a python-can
``virtual`` bus in this process, and python-can-remote's :class:`~can_remote.RemoteServer`
serves that bus over a WebSocket on 127.0.0.1 (never another interface), so the
``canopen402`` driver in another process reaches it with ``canopen.bus.interface:=remote
canopen.bus.channel:=ws://127.0.0.1:PORT/``. Each client gets its own end of the bus and sees
every frame of the others, as on a wire. ``ehs up --driver canopen402`` starts this itself.

``--socketcand-port P`` serves the same bus socketcand-style as well
(:mod:`ehs_sim.stack.socketcand`), for third-party masters (``canopen``'s ``BaseNode402``,
any python-can program: ``interface="socketcand", host="127.0.0.1", port=P,
channel="ehs-drive-sim"``), whose periodic sending python-can-remote 0.3.0 breaks.

Faults can be injected on a schedule (``--inject KIND --inject-at S``: when the drive's
simulated time reaches S seconds), for the driver's supervision to catch.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from ehs_control.core.errors import ConfigError
from ehs_control.core.params import Config
from ehs_sim.drivers.cia402_drive import SimulatedCia402Drive

__all__ = ["DEFAULT_PORT", "DriveServer", "free_port"]

#: python-can-remote's default port.
DEFAULT_PORT = 54701
#: The bus channel the server and the drive share in this process.
CHANNEL = "ehs-drive-sim"


def free_port() -> int:
    """A TCP port on 127.0.0.1 free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class DriveServer:
    """The simulated drive on a virtual bus, served on ``ws://127.0.0.1:port/``."""

    def __init__(
        self, config: Config, port: int = DEFAULT_PORT, socketcand_port: int | None = None
    ) -> None:
        from can_remote import RemoteServer

        from ehs_sim.stack.socketcand import SocketcandServer

        sections = config.as_dict()
        sections["canopen"] = sections["canopen"] | {
            "bus.interface": "virtual",
            "bus.channel": CHANNEL,
        }
        self.drive = SimulatedCia402Drive(sections)
        try:
            self.server = RemoteServer("127.0.0.1", port, interface="virtual", channel=CHANNEL)
        except (OSError, OverflowError) as err:
            self.drive.stop()
            raise ConfigError(f"--port {port}: cannot listen on 127.0.0.1: {err}") from err
        self.port = int(self.server.server_address[1])
        self.url = f"ws://127.0.0.1:{self.port}/"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.socketcand: SocketcandServer | None = None
        if socketcand_port is not None:
            try:
                self.socketcand = SocketcandServer(CHANNEL, socketcand_port)
            except (OSError, OverflowError) as err:
                self.server.server_close()  # (never served: shutdown() would wait for it)
                self.drive.stop()
                raise ConfigError(
                    f"--socketcand-port {socketcand_port}: cannot listen on 127.0.0.1: {err}"
                ) from err

    def start(self) -> DriveServer:
        self.drive.start()
        self.thread.start()
        if self.socketcand is not None:
            self.socketcand.start()
        return self

    def stop(self) -> None:
        if self.socketcand is not None:
            self.socketcand.stop()
        self.server.shutdown()
        self.server.server_close()
        self.drive.stop()

    def serve(
        self,
        duration: float | None,
        inject: tuple[str, float] | None = None,
        stop: Callable[[], bool] = lambda: False,
        note: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        """Run until ``duration`` [s] of wall time has passed (None = until ``stop()``),
        injecting ``(kind, at)`` when the drive's simulated time reaches ``at`` [s]; ``note``
        gets the drive's figures once a second."""
        if inject is not None:  # in every session (the driver resets the drive at open)
            self.drive.inject_at(*inject, every_power_on=True)
        t0 = time.monotonic()
        next_note = t0 + 1.0
        while not stop() and (duration is None or time.monotonic() - t0 < duration):
            time.sleep(0.01)
            if note is not None and time.monotonic() >= next_note:
                next_note += 1.0
                note(self.figures())

    def figures(self) -> dict[str, Any]:
        d = self.drive
        return {
            "state": d.state,
            "syncs": d.syncs,
            "sim_time_s": round(d.sim.plant.time, 4),
            "angle_rad": float(d.sim.plant.x[0]),
            "u_V": d.u,
            "error_code": f"0x{d.error_code:04X}",
            "clients": len(self.server.clients),
        }
