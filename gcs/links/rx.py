"""The fleet endpoint's receive path under a flood: drain the socket in batches, vehicles first (I/O).

asyncio's datagram transport reads one datagram per event-loop iteration (~15-20k/s here); under a
50k/s flood the kernel's buffer overflows and drops datagrams blindly, the vehicles' among them
(false link losses). :class:`ShedReceiver` instead, on every readiness of the socket, reads up to
``batch`` datagrams in a tight ``recvfrom`` loop (a duplicate of the transport's socket, non-blocking)
and sorts them by source: datagrams from a pinned vehicle address go to the vehicle queue (bounded
generously, never shed by foreign traffic), every other source shares a small queue with a per-source
cap; what does not fit is dropped and counted (``rx_shed``). The consumer takes every vehicle datagram
first, then at most ``other_budget`` others per pass, so the tick and the vehicles' liveness keep
their time whatever arrives.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
from collections import deque
from collections.abc import Callable
from typing import Any

from protocol.link import UdpEndpoint

__all__ = ["ShedReceiver", "open_shed_udp"]

Addr = tuple[str, int]
Datagram = tuple[bytes, Addr]


class ShedReceiver(asyncio.DatagramProtocol):
    """The protocol of the fleet socket; :attr:`trusted` is the set of pinned vehicle addresses."""

    def __init__(self, counters: Any, *, batch: int = 256, vehicle_max: int = 16384, other_max: int = 2048,
                 per_source_max: int = 256, max_sources: int = 1024) -> None:
        self.counters = counters
        self.batch = batch
        self.vehicle_max = vehicle_max
        self.other_max = other_max
        self.per_source_max = per_source_max
        self.max_sources = max_sources
        self.trusted: set[Addr] = set()
        self.vehicle: deque[Datagram] = deque()
        self.other: deque[Datagram] = deque()
        self._per_source: dict[Addr, int] = {}
        self.ready = asyncio.Event()
        self._sock: socket.socket | None = None

    # ----------------------------------------------------------------------------- protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        raw = transport.get_extra_info("socket")
        if raw is not None:
            with contextlib.suppress(OSError):
                s = socket.socket(fileno=os.dup(raw.fileno()))  # our own descriptor of the same socket
                s.setblocking(False)
                self._sock = s

    def connection_lost(self, exc: Exception | None) -> None:
        self.close()

    def close(self) -> None:
        s, self._sock = self._sock, None
        if s is not None:
            s.close()

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._take(data, (addr[0], addr[1]))
        s = self._sock
        if s is not None:
            recv = s.recvfrom
            take = self._take
            for _ in range(self.batch):  # what else is waiting, without an event-loop pass per datagram
                try:
                    d, a = recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self.counters.tx_errors += 1  # e.g. ICMP port unreachable surfaced on read
                    break
                take(d, a if len(a) == 2 else (a[0], a[1]))  # IPv6 adds flowinfo, scope
        self.ready.set()

    def error_received(self, exc: Exception) -> None:
        self.counters.tx_errors += 1

    def _take(self, data: bytes, addr: Addr) -> None:
        ctr = self.counters  # a dropped datagram counts in rx_datagrams here, a kept one when parsed
        if addr in self.trusted:
            if len(self.vehicle) < self.vehicle_max:
                self.vehicle.append((data, addr))
            else:
                ctr.rx_datagrams += 1
                ctr.rx_dropped_overflow += 1
            return
        bad = _unframed(data)
        if bad:  # not MAVLink 2 frames end to end: rejected without a parse, counted as the parser would
            ctr.rx_datagrams += 1
            ctr.rx_bytes += len(data)
            ctr.rx_invalid_datagrams += 1
            if bad == 1:
                ctr.rx_bad_data += 1
            else:
                ctr.rx_truncated += 1
            return
        n = self._per_source.get(addr, 0)
        if (len(self.other) >= self.other_max or n >= self.per_source_max
                or (n == 0 and len(self._per_source) >= self.max_sources)):
            ctr.rx_datagrams += 1
            ctr.rx_shed += 1
            return
        self._per_source[addr] = n + 1
        self.other.append((data, addr))

    def poll(self) -> None:
        """Read what the socket holds now (non-blocking), as a readiness event would."""
        s = self._sock
        if s is None:
            return
        try:
            d, a = s.recvfrom(65536)
        except OSError:  # nothing waiting (BlockingIOError) or an ICMP error: nothing to take
            return
        self.datagram_received(d, a)

    def drain_vehicles(self, handle: Callable[[bytes, Addr, float], None], t: float) -> None:
        """Hand every queued vehicle datagram to ``handle`` now (before a liveness verdict: after a
        stall of the event loop the timer may run before the consumer task, with the vehicles'
        datagrams already read and waiting here)."""
        self.poll()
        veh = self.vehicle
        while veh:
            data, addr = veh.popleft()
            handle(data, addr, t)

    # ----------------------------------------------------------------------------- consumer
    def pop_other(self) -> Datagram:
        data, addr = self.other.popleft()
        n = self._per_source.get(addr, 1) - 1
        if n <= 0:
            self._per_source.pop(addr, None)
        else:
            self._per_source[addr] = n
        return data, addr

    async def consume(self, handle: Callable[[bytes, Addr, float], None], clock: Callable[[], float],
                      other_budget_s: float = 0.002) -> None:
        """Until cancelled: every vehicle datagram, then others for at most ``other_budget_s`` of
        ``clock``, then yield (the tick and the socket get their turn)."""
        veh, other = self.vehicle, self.other
        while True:
            if not veh and not other:
                self.ready.clear()
                await self.ready.wait()
            t = clock()
            while veh:
                data, addr = veh.popleft()
                handle(data, addr, t)
            end = t + other_budget_s
            n = 0
            while other:
                data, addr = self.pop_other()
                handle(data, addr, t)
                n += 1
                if n & 15 == 0 and clock() > end:
                    break
            await asyncio.sleep(0)


async def open_shed_udp(host: str, port: int, counters: Any, *, rcvbuf: int = 4 << 20,
                        tx_buffer_limit: int = 1 << 20) -> tuple[UdpEndpoint, ShedReceiver]:
    """Bind ``host:port`` with a :class:`ShedReceiver`; the endpoint sends, the receiver receives."""
    loop = asyncio.get_running_loop()
    rx = ShedReceiver(counters)
    transport, _ = await loop.create_datagram_endpoint(lambda: rx, local_addr=(host, port))
    sock = transport.get_extra_info("socket")
    if sock is not None and rcvbuf > 0:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    return UdpEndpoint(transport, asyncio.Queue(1), counters, tx_buffer_limit), rx


def _unframed(data: bytes) -> int:
    """0 when ``data`` is whole MAVLink 2 frames by their headers (magic, length, signature flag), else
    1 (no magic where a frame must start) or 2 (the last frame runs past the end): the cheap test that
    sheds noise before the parser (which still checks CRC and signature)."""
    n = len(data)
    off = 0
    while off < n:
        if data[off] != 0xFD:
            return 1
        if off + 3 > n:
            return 2
        off += 12 + data[off + 1] + (13 if data[off + 2] & 1 else 0)
    return 0 if off == n and n else 2
