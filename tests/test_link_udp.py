"""protocol.link.udp: the asyncio datagram shell on loopback (queue, overflow, backpressure, bind errors)."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest

from protocol.link import UdpBindError, UdpEndpoint, UdpStats, open_udp

LOOPBACK = "127.0.0.1"


async def _get(ep: UdpEndpoint, timeout: float = 2.0) -> tuple[bytes, tuple[str, int]]:
    return await asyncio.wait_for(ep.queue.get(), timeout)


def test_datagrams_in_through_the_queue_and_out_with_sendto() -> None:
    async def main() -> None:
        stats = UdpStats()
        ep = await open_udp(LOOPBACK, 0, counters=stats)
        try:
            assert ep.local_port > 0 and ep.local_addr == (LOOPBACK, ep.local_port)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
                peer.bind((LOOPBACK, 0))
                peer.settimeout(2.0)
                peer.sendto(b"hello", (LOOPBACK, ep.local_port))
                data, addr = await _get(ep)
                assert (data, addr) == (b"hello", peer.getsockname())
                assert ep.can_send()
                ep.sendto(b"back", addr)
                assert await asyncio.to_thread(peer.recv, 100) == b"back"
            assert stats.rx_dropped_overflow == 0  # datagrams that reach the queue are the owner's to count
        finally:
            ep.close()

    asyncio.run(main())


def test_a_full_queue_drops_and_counts() -> None:
    async def main() -> None:
        stats = UdpStats()
        ep = await open_udp(LOOPBACK, 0, queue_size=3, counters=stats)
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
                for i in range(10):
                    peer.sendto(bytes([i]), (LOOPBACK, ep.local_port))
                deadline = time.monotonic() + 2.0
                while ep.queue.qsize() + stats.rx_dropped_overflow < 10:  # the loop reads the socket
                    assert time.monotonic() < deadline
                    await asyncio.sleep(0.005)
            assert ep.queue.qsize() == 3 and stats.rx_dropped_overflow == 7 and stats.rx_datagrams == 7
            assert [(await _get(ep))[0] for _ in range(3)] == [b"\x00", b"\x01", b"\x02"]
        finally:
            ep.close()

    asyncio.run(main())


def test_receive_buffer_raised_and_send_errors_counted() -> None:
    async def main() -> None:
        stats = UdpStats()
        ep = await open_udp(LOOPBACK, 0, counters=stats, rcvbuf=1 << 18)
        try:
            sock = ep.transport.get_extra_info("socket")
            assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= 1 << 18  # Linux doubles it
            ep.transport.get_protocol().error_received(ConnectionRefusedError())  # type: ignore[attr-defined]
            assert stats.tx_errors == 1
        finally:
            ep.close()

    asyncio.run(main())


class _FakeTransport:
    """What UdpEndpoint reads of an asyncio datagram transport."""

    def __init__(self) -> None:
        self.buffered = 0
        self.sent: list[tuple[bytes, tuple[str, int]]] = []

    def get_extra_info(self, name: str) -> object:
        return (LOOPBACK, 4242) if name == "sockname" else None

    def get_write_buffer_size(self) -> int:
        return self.buffered

    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        self.sent.append((data, addr))


def test_backpressure_when_the_write_buffer_is_full() -> None:
    tr = _FakeTransport()
    ep = UdpEndpoint(tr, asyncio.Queue(1), UdpStats(), tx_buffer_limit=100)  # type: ignore[arg-type]
    assert ep.can_send() and ep.local_port == 4242
    tr.buffered = 100  # the kernel refused datagrams: the transport holds 100 bytes
    assert not ep.can_send()
    tr.buffered = 99
    assert ep.can_send()
    ep.sendto(b"x", (LOOPBACK, 1))
    assert tr.sent == [(b"x", (LOOPBACK, 1))]


def test_bind_error_names_the_address() -> None:
    async def main() -> None:
        ep = await open_udp(LOOPBACK, 0)
        try:
            taken = rf"cannot bind udp 127\.0\.0\.1:{ep.local_port}: "
            with pytest.raises(UdpBindError, match=taken) as info:
                await open_udp(LOOPBACK, ep.local_port)
            assert (info.value.host, info.value.port) == (LOOPBACK, ep.local_port)
        finally:
            ep.close()

    asyncio.run(main())
