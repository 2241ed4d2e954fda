"""The asyncio datagram shell of a MAVLink endpoint (the only module of protocol.link with I/O).

:func:`open_udp` binds one UDP socket and returns a :class:`UdpEndpoint`:

* received datagrams go into a bounded :class:`asyncio.Queue` of ``(data, (host, port))`` that the
  owner drains in its own task; when it is full the datagram is dropped and counted
  (``rx_datagrams`` and ``rx_dropped_overflow``), so a flood costs memory bounded by ``queue_size``;
* ``error_received`` (e.g. ICMP port unreachable from an ``out`` nobody listens on) is counted in
  ``tx_errors``, never fatal;
* the socket's receive buffer is raised to ``rcvbuf`` bytes (room for bursts; the kernel caps it at
  ``net.core.rmem_max``);
* :meth:`UdpEndpoint.can_send` is the backpressure check: False while the transport's write buffer
  (datagrams the kernel refused for now) holds ``tx_buffer_limit`` bytes or more, so a sender drops
  and counts instead of queueing without bound;
* a bind failure raises :class:`UdpBindError` naming the address.

Nothing here knows about vehicles or sysids: one endpoint per vehicle (the fleet) or one for a whole
fleet (the ground station).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from protocol.link.peers import Addr

__all__ = ["DEFAULT_QUEUE_SIZE", "DEFAULT_RCVBUF", "DEFAULT_TX_BUFFER_LIMIT", "UdpBindError", "UdpCounters",
           "UdpEndpoint", "UdpStats", "open_udp"]

DEFAULT_QUEUE_SIZE = 4096
DEFAULT_RCVBUF = 1 << 20
DEFAULT_TX_BUFFER_LIMIT = 1 << 20

Datagram = tuple[bytes, Addr]


class UdpCounters(Protocol):
    """The counters the shell updates (an endpoint's stats object usually has more)."""

    rx_datagrams: int
    rx_dropped_overflow: int
    tx_errors: int


@dataclass
class UdpStats:
    """A plain :class:`UdpCounters`."""

    rx_datagrams: int = 0
    rx_dropped_overflow: int = 0
    tx_errors: int = 0


class UdpBindError(OSError):
    """The socket could not be bound; the message names the address (``cannot bind udp H:P: why``)."""

    def __init__(self, host: str, port: int, reason: str) -> None:
        super().__init__(f"cannot bind udp {host}:{port}: {reason}")
        self.host, self.port, self.reason = host, port, reason


class _DatagramQueueProtocol(asyncio.DatagramProtocol):
    def __init__(self, queue: asyncio.Queue[Datagram], counters: UdpCounters) -> None:
        self.queue = queue
        self.counters = counters

    def datagram_received(self, data: bytes, addr: Any) -> None:
        try:
            self.queue.put_nowait((data, (addr[0], addr[1])))
        except asyncio.QueueFull:
            self.counters.rx_datagrams += 1
            self.counters.rx_dropped_overflow += 1

    def error_received(self, exc: Exception) -> None:
        self.counters.tx_errors += 1


class UdpEndpoint:
    """A bound UDP socket: :attr:`queue` of received datagrams, :meth:`sendto`, :meth:`can_send`."""

    def __init__(self, transport: asyncio.DatagramTransport, queue: asyncio.Queue[Datagram],
                 counters: UdpCounters, tx_buffer_limit: int) -> None:
        self.transport = transport
        self.queue = queue
        self.counters = counters
        #: ``sendto(data, addr)``: the transport's own method (no wrapper on the hot path).
        self.sendto: Callable[[bytes, Addr], None] = transport.sendto
        size: Callable[[], int] = getattr(transport, "get_write_buffer_size", lambda: 0)

        def can_send() -> bool:
            return size() < tx_buffer_limit

        #: True while the transport's write buffer is below ``tx_buffer_limit`` bytes.
        self.can_send: Callable[[], bool] = can_send
        self.local_addr: Addr = tuple(transport.get_extra_info("sockname")[:2])

    @property
    def local_port(self) -> int:
        return int(self.local_addr[1])

    def close(self) -> None:
        self.transport.close()


async def open_udp(bind_host: str, port: int, *, queue_size: int = DEFAULT_QUEUE_SIZE,
                   counters: UdpCounters | None = None, rcvbuf: int = DEFAULT_RCVBUF,
                   tx_buffer_limit: int = DEFAULT_TX_BUFFER_LIMIT) -> UdpEndpoint:
    """Bind ``bind_host:port`` (port 0: ephemeral, see :attr:`UdpEndpoint.local_port`)."""
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[Datagram] = asyncio.Queue(queue_size)
    ctr: UdpCounters = counters if counters is not None else UdpStats()
    try:
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _DatagramQueueProtocol(queue, ctr), local_addr=(bind_host, port))
    except OSError as exc:
        raise UdpBindError(bind_host, port, exc.strerror or str(exc)) from exc
    sock = transport.get_extra_info("socket")
    if sock is not None and rcvbuf > 0:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    return UdpEndpoint(transport, queue, ctr, tx_buffer_limit)
