"""One simulated vehicle's MAVLink 2 endpoint *without sockets*: datagrams in, frames out, tick.

:class:`VehicleLink` wires the link layer of :mod:`protocol.link` to a
:class:`vehicle_sim.model.vehicle.SimVehicle` (physics, autopilot and faults live there; this module only
maps messages and schedules I/O):

* in -- :meth:`VehicleLink.handle_datagram` parses one UDP datagram that arrived on the vehicle's
  socket (:class:`protocol.link.frames.DatagramParser`: whole MAVLink 2 frames only, every rejection
  counted); with a :attr:`VehicleLink.router` (the fleet) messages for other fleet vehicles are
  handed to them (:func:`protocol.link.router.route_of`). :meth:`VehicleLink.receive` then drops a
  copy of a frame from a merged-port sender (a configured ``out``) that this vehicle handled already
  (same bytes from the same address within ``dedup_window_s``,
  :class:`protocol.link.router.Deduplicator`: pymavlink's ``udpin`` and MAVProxy send each frame to
  every vehicle socket they heard), applies the signing policy
  (:class:`protocol.link.signing.SigningPolicy`), admits or refreshes the sender as a peer
  (:class:`protocol.link.peers.PeerTable`: a refused newcomer's message is dropped, counted
  ``rx_peer_refused``) and dispatches through the message table
  (:data:`vehicle_sim.endpoint.handlers.HANDLERS`); a handler's exception is logged and survived, an
  unhandled message type is logged once. With a key and ``SIGNING_REQUIRE = 1`` an *unsigned*
  HEARTBEAT refreshes its peer but is not dispatched: only signed heartbeats feed the GCS failsafe
  (issue 10 D2; counted ``rx_heartbeat_unsigned``).
* out -- frames go through the injected ``send(data, addr)``, checked against the injected
  ``can_send()`` backpressure once per datagram (counted, never queued). A vehicle answers whoever
  sends to it (replies go to the sender's address) and streams to every configured ``out`` plus
  every peer heard within ``peer_timeout_s``, with rates kept per peer
  (:class:`vehicle_sim.endpoint.schedule.StreamSchedule`).
* tick -- :meth:`VehicleLink.tick` runs the physics step (vehicle events become STATUSTEXT), the
  telemetry due at this step and the parameter-list pump.

Telemetry cost (the fleet's hot path, see ``tests/bench_vehicle.py``): each due message is encoded
once per step and the same bytes go to every destination; streams without array fields are packed
by their :class:`protocol.mavlink.FrameEncoder` (:mod:`vehicle_sim.endpoint.streams`: byte-identical to
pymavlink's ``msg.pack``, no message objects); the frames due at one step for one destination share
one datagram (``coalesce``, on by default, as ArduPilot's UDP links pack frames; receivers parse
every frame of a datagram, up to :data:`DATAGRAM_MAX` bytes); a vehicle with nothing due at a step
skips the schedule in O(1).

Link cut (``SIM_LINK_CUT = 1``): every datagram in and every frame out is dropped (and counted),
including the PARAM_SET that would restore it -- a real cut link cannot be un-cut over itself.
Restoration is out of band (:meth:`VehicleLink.set_param_local`, see :class:`vehicle_sim.fleet.Fleet`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping

from protocol import mavlink as mav
from protocol.link.encoder import Encoder
from protocol.link.frames import DatagramParser
from protocol.link.peers import Addr, Channel, PeerTable
from protocol.link.router import Deduplicator, Route, Router, route_of, target_system_of
from protocol.link.signing import ReplayRecord, SigningPolicy, Verdict
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.endpoint import param_protocol, streams
from vehicle_sim.endpoint.handlers import HANDLERS, IGNORED_TYPES, announce_home
from vehicle_sim.endpoint.schedule import StreamSchedule
from vehicle_sim.endpoint.stats import EndpointStats
from vehicle_sim.model.params import ParamError
from vehicle_sim.model.vehicle import SimVehicle

__all__ = ["DATAGRAM_MAX", "SendFn", "VehicleLink"]

#: The longest span of skipped fleet time one step integrates (s); a longer stall loses the rest.
CATCHUP_MAX_S = 10.0

log = logging.getLogger("vehicle_sim.link")

SendFn = Callable[[bytes, Addr], None]

#: Largest coalesced telemetry datagram (bytes): below a 1500-byte MTU with IP/UDP headers.
DATAGRAM_MAX = 1400
#: The same frame from the same address within this long (s) is handled once (as mavlink-router).
DEDUP_WINDOW_S = 0.1
_HEARTBEAT_ID = ml.MAVLINK_MSG_ID_HEARTBEAT


class VehicleLink:
    """One vehicle's MAVLink endpoint logic (no sockets): see the module docstring.

    ``stream_rates_hz``: default rate per message id (0 = off; :func:`.streams.default_rates_hz`);
    ``wall_clock``: Unix time (SYSTEM_TIME, signing timestamps); fleet times ``t`` are seconds since
    the fleet started (``time_boot_ms``). ``replay``: the signing replay record (the fleet shares one
    between its vehicles); ``amplification_guard``: which peers get heartbeats only until known
    (:data:`protocol.link.peers.GUARDS`); ``new_peer_rate_hz``/``new_peer_burst``: the newcomer rate limit.
    """

    def __init__(
        self,
        vehicle: SimVehicle,
        *,
        home: mav.Home,
        stream_rates_hz: Mapping[int, float],
        send: SendFn,
        outs: Iterable[Addr] = (),
        fleet_id: str = "frftc",
        physics_dt_s: float = 0.01,
        signing_key: bytes | None = None,
        signing_strict: bool = False,
        param_burst: int = 5,
        peer_timeout_s: float = 30.0,
        max_peers: int = 8,
        wall_clock: Callable[[], float] = time.time,
        link_id: int = 0,
        can_send: Callable[[], bool] | None = None,
        coalesce: bool = True,
        replay: ReplayRecord | None = None,
        amplification_guard: str = "remote",
        new_peer_rate_hz: float = 10.0,
        new_peer_burst: int = 16,
        dedup_window_s: float = DEDUP_WINDOW_S,
    ) -> None:
        self.vehicle = vehicle
        self.sysid: int = int(vehicle.sysid)
        self.home = home
        self.dt = physics_dt_s
        self.stats = EndpointStats()
        self._send_raw = send
        self._can_send = can_send
        self.coalesce = coalesce
        #: The fleet's router (None: a stand-alone link, messages for others are "wrong target").
        self.router: Router[VehicleLink] | None = None
        self.wall_clock = wall_clock
        self.fleet_id = fleet_id
        self.uid, self.uid2 = streams.vehicle_uid(fleet_id, self.sysid)
        self.param_burst = param_burst
        self.peer_timeout_s = peer_timeout_s
        self.schedule = StreamSchedule(stream_rates_hz, physics_dt_s=physics_dt_s, sysid=self.sysid)
        # Output codec (signs when a key is given); the input parser holds no key: signatures are
        # verified by SigningPolicy so a forged frame cannot disturb the replay state.
        self.tx = mav.make_codec(self.sysid, mav.VEHICLE_COMPID, signing_key=signing_key, link_id=link_id)
        self.encoder = Encoder(self.tx)
        self.parser = DatagramParser(mav.make_codec(self.sysid, mav.VEHICLE_COMPID), self.stats,
                                     count_accepted=False)
        self.signing = (SigningPolicy(signing_key, strict=signing_strict, wall_clock=wall_clock,
                                      replay=replay if replay is not None else ReplayRecord())
                        if signing_key is not None else None)
        self.peers = PeerTable(outs, max_peers=max_peers, peer_timeout_s=peer_timeout_s,
                               new_peer_rate_hz=new_peer_rate_hz, new_peer_burst=new_peer_burst,
                               guard=amplification_guard)
        self.dedup = Deduplicator(dedup_window_s)
        #: The live channel mapping of :attr:`peers` (outs first, then peers).
        self.channels: dict[Addr, Channel] = self.peers.channels
        self.param_queue = param_protocol.ParamListQueue()
        self._logged_types: set[str] = set()
        self._error_logs = 0
        self._last_expiry_s = 0.0
        self.load = 0.0  # fraction of a physics period spent on this vehicle (SYS_STATUS.load)

    # ------------------------------------------------------------------------------ output

    @property
    def link_cut(self) -> bool:
        return bool(self.vehicle.link_cut)

    def set_sender(self, send: SendFn, can_send: Callable[[], bool] | None = None) -> None:
        """(Re)wire the output (the fleet hands over its socket's ``sendto`` once it is bound)."""
        self._send_raw = send
        self._can_send = can_send

    def _deliver(self, buf: bytes, addrs: Iterable[Addr], frames: int = 1) -> None:
        """Send the same datagram (``frames`` encoded frames) to every address; backpressure is
        checked once per datagram. ``tx_messages`` counts frames, ``tx_bytes`` bytes."""
        st = self.stats
        if self._can_send is not None and not self._can_send():
            st.tx_dropped_backpressure += frames * len(list(addrs))
            return
        send = self._send_raw
        n = 0
        for addr in addrs:
            try:
                send(buf, addr)
            except OSError:
                st.tx_errors += frames
                continue
            n += 1
        st.tx_messages += n * frames
        st.tx_bytes += n * len(buf)

    def send_to(self, msg: ml.MAVLink_message, addrs: Iterable[Addr]) -> None:
        """Encode ``msg`` once and send it to every address (dropped and counted while cut)."""
        addrs = list(addrs)
        if not addrs:
            return
        if self.link_cut:
            self.stats.tx_dropped_link_cut += len(addrs)
            return
        self._deliver(self.encoder.encode(msg), addrs)

    def reply(self, msg: ml.MAVLink_message, ch: Channel) -> None:
        self.send_to(msg, (ch.addr,))

    def broadcast(self, msg: ml.MAVLink_message) -> None:
        """To every channel (outs and peers)."""
        self.send_to(msg, list(self.channels))

    # ------------------------------------------------------------------------------- input

    def _channel_for(self, addr: Addr, t: float, signed: bool = False) -> Channel | None:
        """The channel of ``addr`` heard at ``t`` (admitted if new); None when the peer table refuses it."""
        peers = self.peers
        ch = peers.get(addr)
        if ch is None:
            ch, evicted = peers.admit(addr, t, signed)
            if ch is None:
                return None
            if evicted is not None:
                self.param_queue.drop(evicted.addr)
                log.info("vehicle %d: forgetting peer %s:%d (peer table full)", self.sysid, *evicted.addr)
            self.schedule.channel_added()
            log.info("vehicle %d: new peer %s:%d", self.sysid, *addr)
        if peers.heard(ch, t, signed):
            self.schedule.channel_added()  # now known: the streams it asked for start
        return ch

    def handle_datagram(self, data: bytes, addr: Addr, t: float) -> None:
        """Parse one UDP datagram that arrived on this vehicle's socket (frames never span
        datagrams) and dispatch its messages; with a :attr:`router` (the fleet), messages for other
        fleet vehicles are handed to them (see :class:`vehicle_sim.fleet.Fleet`, "Routing")."""
        st = self.stats
        if self.link_cut:
            st.rx_datagrams += 1
            st.rx_bytes += len(data)
            st.rx_dropped_link_cut += 1
            return
        if addr not in self.channels and self._refuse_before_parsing(data, t):
            st.rx_datagrams += 1
            st.rx_bytes += len(data)
            st.rx_peer_refused += 1
            st.rx_invalid_datagrams += 1
            return
        parser = self.parser
        msgs = parser.parse(data)
        if parser.saw_mavlink1:
            # A real MAVLink 1 speaker (valid CRC): its frames are ignored, but its address is
            # remembered so it receives our MAVLink 2 stream and can switch (mavutil does).
            self._channel_for(addr, t)
        valid = 0
        router = self.router
        for msg in msgs:
            if router is not None:
                ts = target_system_of(msg)
                route = route_of(ts, self.sysid, fans_out=router.fans_out(addr))
                if route is Route.TARGETED:
                    assert ts is not None
                    if router.route_targeted(self, msg, addr, t, ts):
                        valid += 1
                        continue  # delivered to its target (or dropped by the target's rules)
                elif route is Route.BROADCAST:
                    router.route_broadcast(self, msg, addr, t)
            if self.receive(msg, addr, t):
                valid += 1
        if valid == 0:
            st.rx_invalid_datagrams += 1

    def _refuse_before_parsing(self, data: bytes, t: float) -> bool:
        """A newcomer's datagram the peer table would refuse anyway (no admission token left) is
        dropped before parsing, the costly step (about 36 us of 45 per datagram): a flood of new
        ports then costs a few us per datagram. A datagram that starts with a signed frame is parsed
        (a signed newcomer is not rate-limited; its signature is checked)."""
        if self.signing is not None and len(data) > 2 and data[0] == ml.PROTOCOL_MARKER_V2 \
                and data[2] & ml.MAVLINK_IFLAG_SIGNED:
            return False
        return not self.peers.can_admit(t)

    def receive(self, msg: ml.MAVLink_message, addr: Addr, t: float, routed: bool = False) -> bool:
        """One well-formed MAVLink 2 message from ``addr``, for this vehicle: de-duplication, signing
        policy, peer admission, dispatch (True when it was valid for this vehicle). ``routed``: it
        arrived on another fleet vehicle's socket, so this vehicle's link cut applies here (a
        datagram on its own socket was checked already)."""
        st = self.stats
        if routed:
            st.rx_routed_in += 1
            if self.link_cut:
                st.rx_dropped_link_cut += 1
                return False
        known = self.peers.get(addr)
        if (known is not None and known.is_out
                and self.dedup.is_duplicate(b"%s:%d|%s" % (addr[0].encode(), addr[1], msg.get_msgbuf()), t)):
            st.rx_duplicates += 1  # a merged-port tool's copy of a frame this vehicle handled already
            return True
        verdict = self._check_signing(msg, addr)
        if verdict is None:
            return False
        signed = verdict is Verdict.SIGNED_OK
        ch = self._channel_for(addr, t, signed)
        if ch is None:
            st.rx_peer_refused += 1
            return False
        st.rx_messages += 1
        ch.src_sysid, ch.src_compid = msg.get_srcSystem(), msg.get_srcComponent()
        if (not signed and self.signing is not None and msg.get_msgId() == _HEARTBEAT_ID
                and self._signing_required()):
            st.rx_heartbeat_unsigned += 1  # with a key only signed heartbeats feed the GCS failsafe
            return True
        self._dispatch(msg, ch, t)
        return True

    def _check_signing(self, msg: ml.MAVLink_message, addr: Addr) -> Verdict | None:
        """This vehicle's signing policy (also for messages routed to it): the verdict if accepted."""
        if self.signing is None:
            return Verdict.UNSIGNED_ACCEPTED
        verdict = self.signing.check(msg, require=self._signing_required(), source=addr)
        if verdict.accepted:
            return verdict
        verdict.count_rejection(self.stats)
        return None

    def _signing_required(self) -> bool:
        try:
            return bool(self.vehicle.params.get(mav.SIGNING_REQUIRE))
        except (ParamError, KeyError):
            return True

    def _dispatch(self, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
        ts = target_system_of(msg)
        if ts is not None and ts not in (0, self.sysid):
            self.stats.rx_wrong_target += 1
            return
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, mav.VEHICLE_COMPID) and ts == self.sysid:
            self.stats.rx_wrong_target += 1
            return
        mtype = msg.get_type()
        handler = HANDLERS.get(mtype)
        if handler is None:
            if mtype not in IGNORED_TYPES:
                self.stats.rx_unhandled += 1
                if self.log_once(mtype):
                    log.info("vehicle %d: ignoring unhandled message type %s (logged once)",
                             self.sysid, mtype)
            return
        try:
            handler(self, msg, ch, t)
        except Exception:
            self.stats.handler_errors += 1
            self._log_error(f"handler for {mtype} failed")

    def log_once(self, key: str) -> bool:
        """True the first time ``key`` is seen (for logging something once per vehicle)."""
        if key in self._logged_types:
            return False
        self._logged_types.add(key)
        return True

    def _log_error(self, what: str) -> None:
        self._error_logs += 1
        if self._error_logs <= 10 or self._error_logs % 1000 == 0:
            log.exception("vehicle %d: %s (error #%d, survived)", self.sysid, what, self._error_logs)

    # --------------------------------------------------------------------------------- tick

    def tick(self, t: float) -> None:
        """One physics step at fleet time ``t``, then the telemetry due at ``t``."""
        self.step(t)
        try:
            self.send_telemetry(t)
        except Exception:
            self.stats.step_errors += 1
            self._log_error("telemetry failed")

    def step(self, t: float) -> None:
        """Physics step at fleet time ``t`` (events become STATUSTEXT).

        Normally one period ``dt``. After the fleet's scheduler skipped steps (the process was not
        scheduled: a loaded host, a SIGSTOP) the aircraft flew on meanwhile: the step integrates the
        whole skipped span (sub-stepped by the model, at most :data:`CATCHUP_MAX_S`), so the vehicle's
        clock (time_boot) and its position stay one trajectory. Before this, the clock jumped by the
        skipped time while the position moved one period: a ground station checking telemetry for
        physical consistency rightly read that as a position jump (measured: 18 m after a 0.6 s stop)."""
        dt = self.dt
        span = t - self.vehicle.t_s
        if span > 1.5 * dt:
            dt = min(span, CATCHUP_MAX_S)
        try:
            events = self.vehicle.step(t, dt)
        except Exception:
            self.stats.step_errors += 1
            self._log_error("physics step failed")
            return
        for ev in events or ():
            text = str(ev.text).encode("utf-8", errors="replace")[:50]
            log.info("vehicle %d: t=%.2f %s: %s", self.sysid, ev.t_s, ev.kind, ev.text)
            self.broadcast(ml.MAVLink_statustext_message(int(ev.severity), text))
        announce_home(self)  # HOME_POSITION after a home change (vcmd: issue 9)

    def send_telemetry(self, t: float) -> None:
        """Send every stream that is due on some channel at ``t`` (each message encoded once)."""
        if t - self._last_expiry_s >= 1.0:
            self._last_expiry_s = t
            self._expire_peers(t)
        if self.schedule.is_due(t):
            self._send_due_streams(t)
        if self.param_queue:
            param_protocol.pump(self)

    def _send_due_streams(self, t: float) -> None:
        self.encoder.refresh_timestamp(self.wall_clock())
        due = self.schedule.collect(t, self.channels.values())
        if not due:
            return
        if self.link_cut:
            self.stats.tx_dropped_link_cut += sum(len(addrs) for _, addrs in due)
            return
        tel = self.vehicle.telemetry()
        out: dict[Addr, list[bytes]] | None = {} if self.coalesce else None
        frame, encode = self.encoder.frame, self.encoder.encode
        by_id = streams.STREAMS_BY_ID
        for mid, addrs in due:
            stream = by_id[mid]
            fast = stream.fast
            if fast is not None:
                fields = stream.fields(self, tel)
                if fields is None:
                    continue
                bufs = [frame(fast, *fields)]
            else:
                bufs = [encode(m) for m in streams.messages(stream, self, tel)]
                if not bufs:
                    continue
            if out is None:
                for buf in bufs:
                    self._deliver(buf, addrs)
                continue
            for addr in addrs:
                pend = out.get(addr)
                if pend is None:
                    out[addr] = list(bufs)
                else:
                    pend += bufs
        if out:
            for addr, bufs in out.items():
                self._deliver_coalesced(bufs, addr)

    def _deliver_coalesced(self, bufs: list[bytes], addr: Addr) -> None:
        """The frames in as few datagrams as fit :data:`DATAGRAM_MAX` bytes (frames never split)."""
        start, size = 0, 0
        for i, b in enumerate(bufs):
            if size and size + len(b) > DATAGRAM_MAX:
                self._deliver(b"".join(bufs[start:i]), (addr,), i - start)
                start, size = i, 0
            size += len(b)
        rest = bufs[start:]
        self._deliver(rest[0] if len(rest) == 1 else b"".join(rest), (addr,), len(rest))

    def _expire_peers(self, t: float) -> None:
        for ch in self.peers.expire(t):
            self.param_queue.drop(ch.addr)
            log.info("vehicle %d: peer %s:%d silent, forgotten", self.sysid, *ch.addr)

    # ------------------------------------------------------------------------------- control

    def set_param_local(self, name: str, value: float, t: float) -> float:
        """Out-of-band parameter set (fault schedule, control port, SIGUSR1): never touches the link."""
        return float(self.vehicle.set_param(name, value, t))
