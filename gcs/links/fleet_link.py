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
  mavlink-router and of the fleet's merged port); the tool side's rules are :mod:`gcs.links.tool_port`.
* **tlog**: every valid frame received and every frame sent, with its time (MAVProxy's format, read by
  ``mavlogdump.py``). A storage error (ENOSPC, EIO) stops the tlog, counts it and raises one
  ``storage_error`` event; the link flies on (:mod:`gcs.links.link_tlog`). Counters:
  :class:`LinkCounters` (:mod:`gcs.links.link_counters`).

Hostile input (issue 14): each sysid's address is pinned (:mod:`gcs.links.pinning`; frames claiming it
from elsewhere are counted, dropped and reported as ``duplicate_sysid``, rate-limited), each position
is gated (:mod:`gcs.links.gate`; a vehicle that keeps failing raises ``implausible_telemetry``), each
setpoint is bounded (:mod:`gcs.links.envelope`, once :attr:`FleetLink.envelope` is set). The mirror
goes only to the configured destinations, whoever writes to the forwarding socket; a tool's commands
are reported as ``tool_command`` events (one per tool per period) and dropped in ``read_only`` mode.
Events leave through :attr:`FleetLink.on_event` ``(kind, reason, sysid, detail)``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import operator
import select
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from gcs.links.envelope import SetpointEnvelope
from gcs.links.gap_model import GapModelConfig
from gcs.links.gate import GateLimits
from gcs.links.link_counters import LinkCounters
from gcs.links.link_tlog import LinkTlog
from gcs.links.liveness import Liveness
from gcs.links.pinning import PinLimits
from gcs.links.rx import ShedReceiver, open_shed_udp
from gcs.links.throttle import Throttle
from gcs.links.tool_port import Addr, ToolPort
from gcs.links.tool_port import fmt_addr as _fmt
from gcs.links.vehicle_view import VehicleView
from protocol.link import (
    DatagramParser,
    Encoder,
    SigningPolicy,
    UdpEndpoint,
    open_udp,
)
from protocol.mavlink import FrameEncoder, make_codec, mavlink2

__all__ = ["FleetLink", "FleetLinkError", "LinkCounters"]

log = logging.getLogger("gcs.links")

RX_QUEUE = 8192

#: Message types the link packs with a precomputed struct layout (:class:`protocol.mavlink.FrameEncoder`)
#: instead of pymavlink's ``msg.pack``: the setpoint of every flown vehicle at the tick rate. The bytes
#: are the same (tests/test_live_fastpath.py); pack() costs ~25 us a frame here, the fast path ~6 us.
_FAST_TYPES = (mavlink2.MAVLink_set_position_target_local_ned_message,)
_SETPOINT_ENCODER = FrameEncoder(mavlink2.MAVLink_set_position_target_local_ned_message)
_VEHICLE_COMPID = 1
_FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED
_MSG_LOCAL_POSITION_NED = 32

_F32_MAX = 3.4e38

EventSink = Callable[[str, str, "int | None", dict[str, Any]], object]


class FleetLinkError(RuntimeError):
    """The link could not start (e.g. the listen port is taken)."""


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
        forward: Addr | list[Addr] | None = None,
        tlog_path: Path | None = None,
        link_timeout_s: float = 0.25,
        link_recover_s: float = 0.1,
        link_adaptive: GapModelConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        gate: GateLimits | None = None,
        pin: PinLimits | None = None,
        read_only: bool = False,
        tool_event_period_s: float = 5.0,
        duplicate_event_period_s: float = 10.0,
    ) -> None:
        self.sysids = [int(s) for s in sysids]
        self.listen = listen
        self.clock = clock
        self.wall_clock = wall_clock
        self.views: dict[int, VehicleView] = {
            s: VehicleView.make(s, Liveness(link_timeout_s, link_recover_s, adaptive=link_adaptive), gate,
                                pin)
            for s in self.sysids
        }
        self.read_only = read_only
        self._dup_throttle = Throttle(duplicate_event_period_s)
        self._tool_throttle = Throttle(tool_event_period_s, max_keys=64)
        #: The flyable envelope of a setpoint (set by the service once the formation's centre is known).
        self.envelope: SetpointEnvelope | None = None
        #: Where events go: (kind, reason, sysid, detail); None = counted only.
        self.on_event: EventSink | None = None
        self.counters = LinkCounters()
        self._tx = Encoder(make_codec(gcs_sysid, gcs_compid, signing_key=signing_key))
        self._signs = signing_key is not None
        self._fast: dict[type, tuple[FrameEncoder, Callable[[Any], tuple[Any, ...]]]] = {
            cls: (FrameEncoder(cls), operator.attrgetter(*cls.fieldnames)) for cls in _FAST_TYPES}
        self._parser = DatagramParser(make_codec(gcs_sysid, gcs_compid), self.counters, count_accepted=False)
        self._signing = (SigningPolicy(signing_key, strict=True, wall_clock=wall_clock)
                         if signing_key else None)
        self._forward_addrs: list[Addr] | None = (
            None if forward is None else [forward] if isinstance(forward, tuple) else list(forward))
        self._tlog = LinkTlog(tlog_path, wall_clock, self.counters, self._event)
        self._main: UdpEndpoint | None = None
        self._rx: ShedReceiver | None = None
        self._tool: ToolPort | None = None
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
            self._main, self._rx = await open_shed_udp(self.listen[0], self.listen[1], self.counters)
            self._refresh_trusted()
            if self._forward_addrs:
                counters = LinkCounters()
                ep = await open_udp("127.0.0.1", 0, queue_size=RX_QUEUE, counters=counters)
                codec = make_codec(255, 190)
                self._tool = ToolPort(ep, list(self._forward_addrs), DatagramParser(codec, counters),
                                      self._tool_throttle, counters=counters)
            self._tlog.open()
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
        if self._rx is not None:
            self._rx.close()
            self._rx = None
        if self._tool is not None:
            self._tool = None
        self._tlog.close()

    async def serve(self) -> None:
        """Receive until cancelled: the fleet endpoint and, with forwarding, the tool endpoint."""
        assert self._main is not None, "not open"
        async with asyncio.TaskGroup() as tg:
            assert self._rx is not None
            tg.create_task(self._rx.consume(self._handle_fleet, self.clock), name="fleet-rx")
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
            pv = view.pin.check(addr, t, position=msg.get_msgId() == _MSG_LOCAL_POSITION_NED,
                                signed=self._signing is not None)
            if not pv.accept:
                st.rx_duplicate_sysid += 1
                self._duplicate(view, addr, t)
                continue
            if pv.moved:
                st.address_moves += 1
                self._event("address_moved", f"vehicle {sysid}: address {_fmt(view.addr)} -> {_fmt(addr)}"
                            + (" (signed frame)" if self._signing is not None else
                               " (the old address silent, a position stream from the new one)"),
                            sysid, old=_fmt(view.addr), new=_fmt(addr))
            st.rx_messages += 1
            accepted += 1
            if view.addr != addr:
                view.addr = addr
                self._refresh_trusted()
            if self._tlog.writer is not None:
                self._tlog.write(bytes(msg.get_msgbuf()))
            rejected = view.gate.rejected
            if view.handle(msg, t):
                self.link_events.append((sysid, "up", t))
            if view.gate.rejected != rejected:
                st.rx_implausible += 1
                self._implausible(view, t)
            elif view.implausible and not view.suspect(t):
                view.implausible = False
            cb = self.on_message
            if cb is not None:
                cb(sysid, msg, t)
        if accepted == 0:
            st.rx_invalid_datagrams += 1
            return
        tool = self._tool
        if tool is not None:
            for dest in tool.addrs:
                self._send_raw(tool.endpoint, data, dest)
            st.forwarded_to_tool += 1

    def _refresh_trusted(self) -> None:
        """The receive path's vehicle addresses (served first under a flood): the pinned ones."""
        if self._rx is not None:
            self._rx.trusted = {v.addr for v in self.views.values() if v.addr is not None}

    def _duplicate(self, view: VehicleView, addr: Addr, t: float) -> None:
        n = self._dup_throttle.hit(view.sysid, t)
        if n is not None:
            self._event("duplicate_sysid", f"vehicle {view.sysid}: {n} frame(s) claiming it from "
                        f"{_fmt(addr)}, not its pinned address {_fmt(view.addr)}: dropped", view.sysid,
                        source=_fmt(addr), pinned=_fmt(view.addr), frames=n, total=view.pin.duplicates)

    def _implausible(self, view: VehicleView, t: float) -> None:
        if view.implausible or not view.suspect(t):
            return
        view.implausible = True
        g = view.gate
        self._event("implausible_telemetry", f"vehicle {view.sysid}: {len(g._recent)} implausible positions "
                    f"within {g.limits.suspect_window_s:g} s (rejected, not flown on): "
                    + ", ".join(f"{k} {v}" for k, v in sorted(g.reasons.items())), view.sysid,
                    rejected=g.rejected, accepted=g.accepted)

    def _event(self, kind: str, reason: str, sysid: int | None, **detail: Any) -> None:
        cb = self.on_event
        log.warning("%s: %s", kind, reason)
        if cb is None:
            return
        try:
            cb(kind, reason, sysid, detail)
        except Exception:  # reporting must never take the receive path down
            self.counters.event_errors += 1
            if self.counters.event_errors == 1:
                log.exception("fleet link: event sink failed; counted, the link goes on")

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
        for frame, dests in tool.route(data, addr, t, self.views, self.read_only, self.counters, self._event):
            if self._tlog.writer is not None:
                self._tlog.write(frame)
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
        message object: the tick's hot path (the bytes of ``send(sysid, MAVLink_set_position_target..)``).

        With an :attr:`envelope`, the setpoint is bounded first (clamped and counted; a non-finite
        one is not sent). Without one, a non-finite or float32-overflowing setpoint is not sent."""
        view = self.views.get(sysid)
        main = self._main
        if view is None or view.addr is None or main is None:
            self.counters.tx_no_address += 1
            return False
        env = self.envelope
        if env is not None:
            b = env.bound((pos_ned_m[0], pos_ned_m[1], pos_ned_m[2]),
                          (vel_ned_mps[0], vel_ned_mps[1], vel_ned_mps[2]),
                          (acc_ned_mps2[0], acc_ned_mps2[1], acc_ned_mps2[2]), yaw_rad)
            if b is None:
                self.counters.tx_setpoints_dropped += 1
                return False
            if b.clamped:
                self.counters.tx_setpoints_clamped += 1
            pos_ned_m, vel_ned_mps, acc_ned_mps2 = b.pos_ned_m, b.vel_ned_mps, b.acc_ned_mps2
            yaw_rad = b.yaw_rad
        elif not all(math.isfinite(x) and abs(x) < _F32_MAX
                     for x in (*pos_ned_m, *vel_ned_mps, *acc_ned_mps2, yaw_rad)):
            self.counters.tx_setpoints_dropped += 1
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
        if self._tlog.writer is not None:
            self._tlog.write(frame)
        return True

    # ----------------------------------------------------------------------------- helpers
    def heartbeat(self) -> int:
        """The GCS HEARTBEAT (MAV_TYPE_GCS) to every vehicle."""
        return self.send_all(mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3))

    def update_liveness(self, t_s: float) -> list[int]:
        """Advance every vehicle's liveness to ``t_s``; the sysids whose link was just lost. When a
        vehicle has been silent for half its timeout, the vehicles' datagrams already received are
        taken first (a stalled event loop must not turn into a false link loss); otherwise the tick
        sees the samples the receive task handled, as before. (Draining at every tick changed the
        live flight: gcs compare's live_transient ratio went from 1.03 to 1.22-1.29, not understood.)"""
        rx = self._rx
        if rx is not None and any(v.liveness.age_s(t_s) > 0.5 * v.liveness.timeout_s
                                  for v in self.views.values()):
            rx.drain_vehicles(self._handle_fleet, t_s)
        lost = [s for s, v in self.views.items() if v.liveness.update(t_s)]
        self.link_events.extend((s, "lost", t_s) for s in lost)
        return lost

    def rx_pending(self) -> bool:
        """True while fleet datagrams wait unread (in the receive queue or the socket): after a stall
        of this process they are there on resume, and liveness must not be judged before they are
        read."""
        ep, rx = self._main, self._rx
        if ep is None or rx is None:
            return False
        if rx.vehicle:  # read from the socket, not yet handled by the consumer
            return True
        sock = ep.transport.get_extra_info("socket")
        if sock is None:
            return False
        ready, _, _ = select.select([sock.fileno()], [], [], 0)
        return bool(ready)

    def drain_link_events(self) -> list[tuple[int, str, float]]:
        out, self.link_events = self.link_events, []
        return out

