"""The ground station's MAVLink link to the whole fleet: one UDP endpoint, routing by sysid (I/O).

Every vehicle streams to the one listening address (``vehicle-sim --out 127.0.0.1:14550``); the link
learns each vehicle's address from its traffic and sends to it (mavutil's ``udpin`` follows one peer;
this endpoint keeps one per sysid, as mavlink-router does). Per vehicle it keeps a
:class:`gcs.links.vehicle_view.VehicleView` (liveness from any valid message, not only heartbeats).

* **Signing** (``signing_key``): every frame we send is signed; a frame that claims a fleet sysid must
  carry a valid signature (unsigned, wrongly signed and replayed ones are dropped and counted), as the
  vehicles require of us.
* **Forwarding port** (``forward``): every datagram from the fleet is mirrored to a tool
  (``mavproxy.py --master=udpin:127.0.0.1:14551``) from a socket of its own; what the tool sends back
  is routed by ``target_system`` to that vehicle (``0``/none: to every vehicle), byte for byte, from
  the main socket, so the vehicles' replies come back here and are mirrored in turn. The same frame
  from the tool within 0.1 s is passed on once (:class:`protocol.link.Deduplicator`, the rule of
  mavlink-router and of the fleet's merged port).
* **tlog**: every valid frame received and every frame sent, with its time (MAVProxy's format, read by
  ``mavlogdump.py``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import operator
import select
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.links.gap_model import GapModelConfig
from gcs.links.liveness import Liveness
from gcs.links.vehicle_view import VehicleView
from protocol.link import (
    DatagramParser,
    Deduplicator,
    Encoder,
    FrameCounters,
    SigningPolicy,
    TlogWriter,
    UdpEndpoint,
    open_udp,
    target_system_of,
)
from protocol.mavlink import FrameEncoder, make_codec, mavlink2

__all__ = ["FleetLink", "FleetLinkError", "LinkCounters"]

log = logging.getLogger("gcs.links")

Addr = tuple[str, int]

RX_QUEUE = 8192
_TOOL_DEDUP_WINDOW_S = 0.1

#: Message types the link packs with a precomputed struct layout (:class:`protocol.mavlink.FrameEncoder`)
#: instead of pymavlink's ``msg.pack``: the setpoint of every flown vehicle at the tick rate. The bytes
#: are the same (tests/test_live_fastpath.py); pack() costs ~25 us a frame here, the fast path ~6 us.
_FAST_TYPES = (mavlink2.MAVLink_set_position_target_local_ned_message,)
_SETPOINT_ENCODER = FrameEncoder(mavlink2.MAVLink_set_position_target_local_ned_message)
_VEHICLE_COMPID = 1
_FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED


class FleetLinkError(RuntimeError):
    """The link could not start (e.g. the listen port is taken)."""


@dataclass
class LinkCounters(FrameCounters):
    """Receive counters of the fleet endpoint (the frame checks of :class:`FrameCounters`) and ours."""

    rx_unknown_sysid: int = 0  # valid frames from a sysid that is not in the fleet (ignored)
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    rx_replay: int = 0
    rx_dropped_overflow: int = 0
    tx_messages: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0
    tx_no_address: int = 0  # a send to a vehicle not heard yet
    tx_dropped_backpressure: int = 0
    forwarded_to_tool: int = 0  # datagrams mirrored to the tool
    from_tool: int = 0  # frames the tool sent, passed to the fleet
    from_tool_duplicates: int = 0
    from_tool_unroutable: int = 0  # a target the fleet does not have

    def as_dict(self) -> dict[str, int]:
        import dataclasses

        return dataclasses.asdict(self)


@dataclass
class _Tool:
    endpoint: UdpEndpoint
    addr: Addr
    parser: DatagramParser
    dedup: Deduplicator = field(default_factory=lambda: Deduplicator(_TOOL_DEDUP_WINDOW_S))
    counters: LinkCounters = field(default_factory=lambda: LinkCounters())


class FleetLink:
    """See the module docstring. Create, ``await open()``, run ``await serve()`` in a task, ``close()``."""

    def __init__(
        self,
        sysids: Iterable[int],
        *,
        listen: Addr = ("127.0.0.1", 14550),
        gcs_sysid: int = 255,
        gcs_compid: int = 190,
        signing_key: bytes | None = None,
        forward: Addr | None = None,
        tlog_path: Path | None = None,
        link_timeout_s: float = 0.25,
        link_recover_s: float = 0.1,
        link_adaptive: GapModelConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.sysids = [int(s) for s in sysids]
        self.listen = listen
        self.clock = clock
        self.wall_clock = wall_clock
        self.views: dict[int, VehicleView] = {
            s: VehicleView(s, Liveness(link_timeout_s, link_recover_s, adaptive=link_adaptive))
            for s in self.sysids
        }
        self.counters = LinkCounters()
        self._tx = Encoder(make_codec(gcs_sysid, gcs_compid, signing_key=signing_key))
        self._signs = signing_key is not None
        self._fast: dict[type, tuple[FrameEncoder, Callable[[Any], tuple[Any, ...]]]] = {
            cls: (FrameEncoder(cls), operator.attrgetter(*cls.fieldnames)) for cls in _FAST_TYPES}
        self._parser = DatagramParser(make_codec(gcs_sysid, gcs_compid), self.counters, count_accepted=False)
        self._signing = (SigningPolicy(signing_key, strict=True, wall_clock=wall_clock)
                         if signing_key else None)
        self._forward_addr = forward
        self._tlog_path = tlog_path
        self._tlog: TlogWriter | None = None
        self._main: UdpEndpoint | None = None
        self._tool: _Tool | None = None
        #: Called with (sysid, msg, t_s) for every accepted message (after the view is updated).
        self.on_message: Callable[[int, Any, float], None] | None = None
        #: Link state changes (sysid, "up" | "lost", t_s), drained by the owner.
        self.link_events: list[tuple[int, str, float]] = []

    # --------------------------------------------------------------------------- lifecycle
    @property
    def local_addr(self) -> Addr:
        assert self._main is not None, "not open"
        return (self.listen[0], self._main.local_port)

    @property
    def tool_local_addr(self) -> Addr | None:
        return None if self._tool is None else ("127.0.0.1", self._tool.endpoint.local_port)

    async def open(self) -> None:
        try:
            self._main = await open_udp(self.listen[0], self.listen[1], queue_size=RX_QUEUE,
                                        counters=self.counters)
            if self._forward_addr is not None:
                counters = LinkCounters()
                ep = await open_udp("127.0.0.1", 0, queue_size=RX_QUEUE, counters=counters)
                codec = make_codec(255, 190)
                self._tool = _Tool(ep, self._forward_addr, DatagramParser(codec, counters), counters=counters)
            if self._tlog_path is not None:
                self._tlog_path.parent.mkdir(parents=True, exist_ok=True)
                self._tlog = TlogWriter(self._tlog_path)
        except OSError as exc:
            self.close()
            raise FleetLinkError(f"cannot open the fleet link: {exc}") from exc
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close the sockets and the tlog (complete: flushed). Idempotent."""
        for ep in (self._main, self._tool.endpoint if self._tool else None):
            if ep is not None:
                with contextlib.suppress(Exception):
                    ep.close()
        self._main = None
        if self._tool is not None:
            self._tool = None
        if self._tlog is not None:
            tl, self._tlog = self._tlog, None
            tl.close()

    async def serve(self) -> None:
        """Receive until cancelled: the fleet endpoint and, with forwarding, the tool endpoint."""
        assert self._main is not None, "not open"
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._rx_loop(self._main, self._handle_fleet), name="fleet-rx")
            if self._tool is not None:
                tg.create_task(self._rx_loop(self._tool.endpoint, self._handle_tool), name="tool-rx")

    async def _rx_loop(self, ep: UdpEndpoint, handle: Callable[[bytes, Addr, float], None]) -> None:
        q = ep.queue
        while True:
            data, addr = await q.get()
            handle(data, addr, self.clock())
            for _ in range(256):  # drain without a yield per datagram, bounded
                try:
                    data, addr = q.get_nowait()
                except asyncio.QueueEmpty:
                    break
                handle(data, addr, self.clock())

    # ----------------------------------------------------------------------------- inbound
    def _handle_fleet(self, data: bytes, addr: Addr, t: float) -> None:
        st = self.counters
        accepted = 0
        for msg in self._parser.parse(data):
            sysid = msg.get_srcSystem()
            view = self.views.get(sysid)
            if view is None:
                st.rx_unknown_sysid += 1
                continue
            if self._signing is not None and not self._signed_ok(msg):
                continue
            st.rx_messages += 1
            accepted += 1
            view.addr = addr
            if self._tlog is not None:
                self._tlog.write(bytes(msg.get_msgbuf()), self.wall_clock())
            if view.handle(msg, t):
                self.link_events.append((sysid, "up", t))
            cb = self.on_message
            if cb is not None:
                cb(sysid, msg, t)
        if accepted == 0:
            st.rx_invalid_datagrams += 1
            return
        tool = self._tool
        if tool is not None:
            self._send_raw(tool.endpoint, data, tool.addr)
            st.forwarded_to_tool += 1

    def _signed_ok(self, msg: Any) -> bool:
        assert self._signing is not None
        verdict = self._signing.check(msg)
        if verdict.accepted:
            return True
        verdict.count_rejection(self.counters)
        return False

    def _handle_tool(self, data: bytes, addr: Addr, t: float) -> None:
        tool = self._tool
        main = self._main
        if tool is None or main is None:
            return
        tool.addr = addr  # answer the tool where it is (a restarted MAVProxy may use another port)
        st = self.counters
        for msg in tool.parser.parse(data):
            frame = bytes(msg.get_msgbuf())
            if tool.dedup.is_duplicate(frame, t):
                st.from_tool_duplicates += 1
                continue
            target = target_system_of(msg)
            if target in (None, 0):
                dests = [v.addr for v in self.views.values() if v.addr is not None]
            else:
                view = self.views.get(target)
                if view is None or view.addr is None:
                    st.from_tool_unroutable += 1
                    continue
                dests = [view.addr]
            st.from_tool += 1
            if self._tlog is not None:
                self._tlog.write(frame, self.wall_clock())
            for d in dests:
                self._send_raw(main, frame, d)

    # ---------------------------------------------------------------------------- outbound
    def _send_raw(self, ep: UdpEndpoint, data: bytes, addr: Addr) -> bool:
        st = self.counters
        if not ep.can_send():
            st.tx_dropped_backpressure += 1
            return False
        try:
            ep.sendto(data, addr)
        except OSError:
            st.tx_errors += 1
            return False
        return True

    def encode(self, msg: Any) -> bytes:
        """One signed (with a key) frame of ``msg`` with our next sequence number."""
        if self._signs:
            self._tx.refresh_timestamp(self.wall_clock())
        fast = self._fast.get(type(msg))
        if fast is not None:
            enc, fields = fast
            return self._tx.frame(enc, *fields(msg))
        return self._tx.encode(msg)

    def encode_fields(self, encoder: FrameEncoder, *fields: float) -> bytes:
        """One frame packed straight from constructor-order ``fields`` (no message object)."""
        if self._signs:
            self._tx.refresh_timestamp(self.wall_clock())
        return self._tx.frame(encoder, *fields)

    def send_setpoint(self, sysid: int, time_boot_ms: int, type_mask: int, pos_ned_m: tuple[float, ...],
                      vel_ned_mps: tuple[float, ...], acc_ned_mps2: tuple[float, ...], yaw_rad: float
                      ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) to vehicle ``sysid``, packed without a
        message object: the tick's hot path (the bytes of ``send(sysid, MAVLink_set_position_target..)``)."""
        view = self.views.get(sysid)
        main = self._main
        if view is None or view.addr is None or main is None:
            self.counters.tx_no_address += 1
            return False
        frame = self.encode_fields(
            _SETPOINT_ENCODER, time_boot_ms & 0xFFFFFFFF, sysid, _VEHICLE_COMPID, _FRAME_LOCAL_NED, type_mask,
            *pos_ned_m, *vel_ned_mps, *acc_ned_mps2, yaw_rad, 0.0)
        return self._send_frame(main, frame, view.addr)

    def send_frame(self, sysid: int, frame: bytes) -> bool:
        """Send an encoded frame (:meth:`encode_fields`) to vehicle ``sysid``; False if not heard yet."""
        view = self.views.get(sysid)
        main = self._main
        if view is None or view.addr is None or main is None:
            self.counters.tx_no_address += 1
            return False
        return self._send_frame(main, frame, view.addr)

    def send(self, sysid: int, msg: Any) -> bool:
        """Send ``msg`` to vehicle ``sysid``; False when it was not heard yet or the send failed."""
        view = self.views.get(sysid)
        main = self._main
        if view is None or view.addr is None or main is None:
            self.counters.tx_no_address += 1
            return False
        frame = self.encode(msg)
        return self._send_frame(main, frame, view.addr)

    def send_all(self, msg: Any) -> int:
        """Send one frame of ``msg`` to every vehicle heard so far (a HEARTBEAT); how many got it."""
        main = self._main
        addrs = {v.addr for v in self.views.values() if v.addr is not None}
        if main is None or not addrs:
            return 0
        frame = self.encode(msg)
        return sum(self._send_frame(main, frame, a) for a in addrs)

    def _send_frame(self, ep: UdpEndpoint, frame: bytes, addr: Addr) -> bool:
        if not self._send_raw(ep, frame, addr):
            return False
        st = self.counters
        st.tx_messages += 1
        st.tx_bytes += len(frame)
        if self._tlog is not None:
            self._tlog.write(frame, self.wall_clock())
        return True

    # ----------------------------------------------------------------------------- helpers
    def heartbeat(self) -> int:
        """The GCS HEARTBEAT (MAV_TYPE_GCS) to every vehicle."""
        return self.send_all(mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3))

    def update_liveness(self, t_s: float) -> list[int]:
        """Advance every vehicle's liveness to ``t_s``; the sysids whose link was just lost."""
        lost = [s for s, v in self.views.items() if v.liveness.update(t_s)]
        self.link_events.extend((s, "lost", t_s) for s in lost)
        return lost

    def rx_pending(self) -> bool:
        """True while fleet datagrams wait unread (in the receive queue or the socket): after a stall
        of this process they are there on resume, and liveness must not be judged before they are
        read."""
        ep = self._main
        if ep is None:
            return False
        if not ep.queue.empty():
            return True
        sock = ep.transport.get_extra_info("socket")
        if sock is None:
            return False
        ready, _, _ = select.select([sock.fileno()], [], [], 0)
        return bool(ready)

    def drain_link_events(self) -> list[tuple[int, str, float]]:
        out, self.link_events = self.link_events, []
        return out
