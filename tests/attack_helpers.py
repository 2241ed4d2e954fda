"""Shared pieces of the attack tests and benchmark (loopback only, bounded in count and time).

* :class:`Wire` -- a socketless :class:`~vehicle_sim.endpoint.link.VehicleLink` with GCS codecs at the far end
  of its injected ``send()``: frames in at a given fleet time, what it sent recorded per address;
* :func:`flood_from_new_ports` -- one datagram from each of ``count`` fresh ephemeral 127.0.0.1 ports;
* :class:`HeartbeatPump` -- a legitimate GCS's 1 Hz HEARTBEAT from a :class:`tests.conftest.MavClient`.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from protocol import mavlink as mav
from protocol.link import DatagramParser, Encoder
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.endpoint.link import VehicleLink
from vehicle_sim.model.vehicle import SimVehicle

LOOPBACK = "127.0.0.1"
GCS_ADDR = (LOOPBACK, 14550)
KEY = bytes(range(1, 33))


def gcs_heartbeat() -> ml.MAVLink_heartbeat_message:
    return ml.MAVLink_heartbeat_message(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


class Wire:
    """A VehicleLink without sockets; ``sent`` holds ``(bytes, addr)`` of everything it sent."""

    def __init__(self, sysid: int = 1, *, key: bytes | None = None, wall: Callable[[], float] | None = None,
                 rates: dict[int, float] | None = None, **link_kw: Any) -> None:
        self.sent: list[tuple[bytes, tuple[str, int]]] = []
        self.wall_s = 1.8e9
        self.link = VehicleLink(SimVehicle(sysid), home=mav.DEFAULT_HOME,
                                stream_rates_hz=rates if rates is not None else {},
                                send=lambda b, a: self.sent.append((b, a)), signing_key=key,
                                wall_clock=wall or (lambda: self.wall_s), **link_kw)
        self.parser = DatagramParser(mav.make_codec(255, 190))

    def encoder(self, sysid: int = 255, key: bytes | None = None, link_id: int = 0) -> Encoder:
        return Encoder(mav.make_codec(sysid, 190, signing_key=key, link_id=link_id))

    def frame(self, msg: ml.MAVLink_message, enc: Encoder | None = None) -> bytes:
        enc = enc or self.encoder()
        enc.refresh_timestamp(self.wall_s)
        return enc.encode(msg)

    def send(self, data: bytes, addr: tuple[str, int], t: float) -> None:
        self.link.handle_datagram(data, addr, t)

    def run(self, t0: float, t1: float, dt: float = 0.01) -> float:
        """Tick the link from ``t0`` to ``t1`` (fleet seconds); returns the last time ticked."""
        t = t0
        while t < t1 - 1e-9:
            t = round(t + dt, 6)
            self.link.tick(t)
        return t

    def bytes_to(self, addr: tuple[str, int]) -> int:
        return sum(len(b) for b, a in self.sent if a == addr)

    def messages_to(self, addr: tuple[str, int]) -> list[Any]:
        return [m for b, a in self.sent if a == addr for m in self.parser.parse(b)]


def flood_from_new_ports(target: tuple[str, int], payload: bytes | Callable[[int], bytes], count: int,
                         rate_hz: float | None = None, stop: threading.Event | None = None) -> int:
    """Send one datagram from each of ``count`` fresh ephemeral loopback ports (at ``rate_hz``, or as
    fast as possible); returns how many were sent. Bounded by ``count``."""
    sent = 0
    t0 = time.monotonic()
    for i in range(count):
        if stop is not None and stop.is_set():
            break
        if rate_hz:
            lag = t0 + i / rate_hz - time.monotonic()
            if lag > 0:
                time.sleep(lag)
        data = payload(i) if callable(payload) else payload
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((LOOPBACK, 0))
            try:
                s.sendto(data, target)
            except OSError:
                continue
        sent += 1
    return sent


class HeartbeatPump:
    """Sends a GCS HEARTBEAT through ``client`` every ``period_s`` until stopped (a real GCS does)."""

    def __init__(self, client: Any, period_s: float = 1.0) -> None:
        self.client = client
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hb-pump", daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.client.heartbeat()
            self._stop.wait(self.period_s)

    def __enter__(self) -> HeartbeatPump:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
