"""MAVLink 2 UDP endpoints of the simulated fleet, and the fleet runner (one asyncio process).

Layers (after Skybrush's ``ext/mavlink``: a protocol module beside a thin network module):

* :class:`VehicleLink` -- one vehicle's MAVLink endpoint *without sockets*: datagrams in
  (:meth:`VehicleLink.handle_datagram`), frames out through an injected ``send(data, addr)``; the
  physics step and the telemetry schedule run in :meth:`VehicleLink.tick`. Inbound messages go
  through a dispatch table; a handler's exception is logged and survived; an unhandled message
  type is logged once. Physics, autopilot and faults live in :class:`vehicle_sim.vehicle.SimVehicle`;
  this module only maps messages and schedules I/O.
* :class:`DeadlineScheduler` -- the fixed-rate clock (``next_deadline += dt``; late steps counted,
  never ``sleep(dt)`` drift), with an injectable clock.
* :class:`Fleet` -- binds one UDP socket per vehicle (``base_port + i - 1`` on 127.0.0.1; port 0 =
  ephemeral, the chosen ports in :attr:`Fleet.ports`), runs the physics loop and one receive task
  per vehicle in an :class:`asyncio.TaskGroup` with bounded queues, and closes every socket in
  ``finally``.

Peers and streams. A vehicle answers whoever sends to it (replies go to the sender's address) and
streams to every configured ``out`` plus every peer heard within ``peer_timeout_s``. Stream rates
are kept per peer ("channel"), as ArduPilot keeps them per serial channel: a MAVProxy asking for
4 Hz with REQUEST_DATA_STREAM does not slow the 50 Hz position stream another GCS relies on.
In a fleet, messages for another vehicle (``target_system``) and broadcasts from the merged port are
routed between the vehicles' sockets like mavlink-router does (see :class:`Fleet`, "Routing").
Every message in :data:`STREAM_IDS` can be streamed (SET_MESSAGE_INTERVAL accepts exactly these, DENIED
otherwise, as ArduPilot), including GPS_RAW_INT (2 Hz default: 3D fix, 10 satellites, SITL-like
HDOP/VDOP) and EXTENDED_SYS_STATE (1 Hz: IN_AIR, VTOL undefined), which MAVSDK's gps_info() and
in_air()/landed_state() are built from; HOME_POSITION and AUTOPILOT_VERSION are off by default.

Telemetry cost (the fleet's hot path, see ``tests/bench_vehicle.py``): each due message is encoded
once per step and the same bytes go to every destination; the high-rate streams are packed by
:class:`protocol.mavlink.FrameEncoder` (byte-identical to pymavlink's ``msg.pack``, no message
objects); the frames due at one step for one destination share one datagram (``telemetry.coalesce``,
on by default, as ArduPilot's UDP links pack frames; receivers parse every frame of a datagram);
new streams are phased per vehicle (:meth:`VehicleLink._stream_phase`) so a fleet's load is even
over the 100 Hz steps; a vehicle with nothing due at a step skips the schedule in O(1).

Link cut (``SIM_LINK_CUT = 1``): every datagram in and every frame out is dropped (and counted),
including the PARAM_SET that would restore it -- a real cut link cannot be un-cut over itself.
Restoration is out of band: a ``[[faults]]`` entry with ``restore_at_s`` in the fleet file, the
loopback text control port (``restore 2`` / ``set 2 SIM_LINK_CUT 0``, see :class:`ControlProtocol`)
or SIGUSR1 to the process (restores every vehicle), see :meth:`Fleet.restore_links`.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import hashlib
import json
import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from protocol import mavlink as pm
from protocol.ardupilot import DATA_STREAM_GROUPS, base_mode_for
from protocol.link.encoder import Encoder
from protocol.link.frames import DatagramParser, FrameCounters
from protocol.link.peers import Channel, PeerTable
from protocol.link.router import Route, route_of, target_system_of
from protocol.link.router import Router as _Router
from protocol.link.scheduler import DeadlineScheduler
from protocol.link.signing import SigningPolicy, Verdict
from protocol.link.udp import UdpBindError, UdpEndpoint, open_udp
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.params import ParamError, ParamStore

__all__ = [
    "DATA_STREAM_GROUPS",
    "STREAM_IDS",
    "Channel",
    "DeadlineScheduler",
    "EndpointStats",
    "FaultSchedule",
    "Fleet",
    "FleetError",
    "FleetStats",
    "VehicleLink",
    "vehicle_uid",
]

log = logging.getLogger("vehicle_sim.endpoint")

Addr = tuple[str, int]
SendFn = Callable[[bytes, Addr], None]

# ----------------------------------------------------------------------------------- streams

MSG_HEARTBEAT = ml.MAVLINK_MSG_ID_HEARTBEAT
MSG_LOCAL_POSITION_NED = ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL_POSITION_INT = ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_ATTITUDE = ml.MAVLINK_MSG_ID_ATTITUDE
MSG_VFR_HUD = ml.MAVLINK_MSG_ID_VFR_HUD
MSG_SYS_STATUS = ml.MAVLINK_MSG_ID_SYS_STATUS
MSG_SYSTEM_TIME = ml.MAVLINK_MSG_ID_SYSTEM_TIME
MSG_POSITION_TARGET_LOCAL_NED = ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
MSG_NAMED_VALUE_FLOAT = ml.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
MSG_AUTOPILOT_VERSION = ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_HOME_POSITION = ml.MAVLINK_MSG_ID_HOME_POSITION
MSG_EXTENDED_SYS_STATE = ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_GPS_RAW_INT = ml.MAVLINK_MSG_ID_GPS_RAW_INT

#: Every message the vehicle can produce on a schedule: MAV_CMD_SET_MESSAGE_INTERVAL accepts exactly
#: these (ArduPilot answers DENIED for an id it has no ap_message for; so do we). The default rates
#: come from ``[telemetry]`` (TelemetryRates); HOME_POSITION and AUTOPILOT_VERSION are off by default
#: (sent on request, as ArduPlane does) but may be streamed. The order is the frame order in a
#: coalesced datagram.
STREAM_IDS: tuple[int, ...] = (
    MSG_HEARTBEAT,
    MSG_LOCAL_POSITION_NED,
    MSG_GLOBAL_POSITION_INT,
    MSG_ATTITUDE,
    MSG_VFR_HUD,
    MSG_SYS_STATUS,
    MSG_SYSTEM_TIME,
    MSG_POSITION_TARGET_LOCAL_NED,
    MSG_NAMED_VALUE_FLOAT,
    MSG_GPS_RAW_INT,
    MSG_EXTENDED_SYS_STATE,
    MSG_HOME_POSITION,
    MSG_AUTOPILOT_VERSION,
)

#: Messages MAV_CMD_REQUEST_MESSAGE can ask for (besides the streams).
REQUESTABLE_IDS: frozenset[int] = frozenset(STREAM_IDS)

#: Streams off by default in every configuration (on request, or when a GCS sets an interval).
_ON_REQUEST_IDS = (MSG_HOME_POSITION, MSG_AUTOPILOT_VERSION)

#: GPS_RAW_INT of a healthy simulated receiver, SITL-like: 3D fix, 10 satellites, HDOP 1.21 and VDOP
#: 2.00 (eph/epv are DOP * 100, unitless), 0.3 m / 0.5 m horizontal / vertical and 0.1 m/s speed
#: accuracy (mm, mm/s); the ellipsoid altitude equals AMSL (no geoid model), no GPS yaw (0).
GPS_FIX_TYPE = ml.GPS_FIX_TYPE_3D_FIX
GPS_SATELLITES = 10
GPS_EPH, GPS_EPV = 121, 200
GPS_H_ACC_MM, GPS_V_ACC_MM, GPS_VEL_ACC_MMPS = 300, 500, 100

#: EXTENDED_SYS_STATE: no VTOL configuration (MAV_VTOL_STATE_UNDEFINED, as ArduPlane without a
#: quadplane); the simulated planes have no ground phase, so they are always MAV_LANDED_STATE_IN_AIR
#: (ArduPlane: IN_AIR while ``is_flying()``).
VTOL_STATE = ml.MAV_VTOL_STATE_UNDEFINED
LANDED_STATE = ml.MAV_LANDED_STATE_IN_AIR

#: SYS_STATUS battery: a full 3S pack (12.6 V, 100 %), no current sensor (-1) and no drain: the
#: dynamics have no energy budget, and a drain would only make long runs trip GCS low-battery alarms.
#: (ArduPilot SITL starts at 100 % too, and drains with its simulated current.)
BATTERY_MV, BATTERY_CURRENT_CA, BATTERY_REMAINING_PCT = 12600, -1, 100

CAPABILITIES = (
    ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | ml.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | ml.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | ml.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | ml.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | ml.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | ml.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)
#: Reported as ArduPlane 4.5.0 (official) so tools use ArduPlane 4.5 parameter names.
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | ml.FIRMWARE_VERSION_TYPE_OFFICIAL

_SENSORS = (
    ml.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | ml.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | ml.MAV_SYS_STATUS_SENSOR_3D_MAG
    | ml.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | ml.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | ml.MAV_SYS_STATUS_SENSOR_GPS
    | ml.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | ml.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | ml.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | ml.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | ml.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | ml.MAV_SYS_STATUS_AHRS
    | ml.MAV_SYS_STATUS_SENSOR_BATTERY
)

_INT32_MAX = 2**31 - 1

#: Largest coalesced telemetry datagram (bytes): below a 1500-byte MTU with IP/UDP headers.
_DATAGRAM_MAX = 1400

#: New streams are phased per vehicle over at most this many physics steps (VehicleLink._stream_phase).
_PHASE_SPREAD_STEPS = 10

#: Byte-identical fast encoders of the high-rate streams (see protocol.mavlink.FrameEncoder).
_ENC_HEARTBEAT = pm.FrameEncoder(ml.MAVLink_heartbeat_message)
_ENC_LOCAL_POSITION_NED = pm.FrameEncoder(ml.MAVLink_local_position_ned_message)
_ENC_GLOBAL_POSITION_INT = pm.FrameEncoder(ml.MAVLink_global_position_int_message)
_ENC_ATTITUDE = pm.FrameEncoder(ml.MAVLink_attitude_message)
_ENC_VFR_HUD = pm.FrameEncoder(ml.MAVLink_vfr_hud_message)
_ENC_GPS_RAW_INT = pm.FrameEncoder(ml.MAVLink_gps_raw_int_message)
_ENC_EXTENDED_SYS_STATE = pm.FrameEncoder(ml.MAVLink_extended_sys_state_message)

#: Messages we receive and deliberately do nothing with (no "unhandled" log for them).
_IGNORED_TYPES = frozenset(
    {"SYSTEM_TIME", "RADIO_STATUS", "COMMAND_ACK", "PARAM_VALUE", "STATUSTEXT", "MISSION_ACK",
     "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "SYS_STATUS",
     "POSITION_TARGET_LOCAL_NED", "MESSAGE_INTERVAL", "AUTOPILOT_VERSION", "PING", "RC_CHANNELS",
     "GPS_RAW_INT", "EXTENDED_SYS_STATE", "HOME_POSITION"}
)


def vehicle_uid(fleet_id: str, sysid: int) -> tuple[int, list[int]]:
    """AUTOPILOT_VERSION (uid, uid2): SHA-256 of ``fleet_id:sysid``, distinct for every vehicle."""
    d = hashlib.sha256(f"{fleet_id}:{sysid}".encode()).digest()
    uid = int.from_bytes(d[:8], "little") or 1
    return uid, list(d[8:26])


def _clamp_int(v: float, lo: int, hi: int) -> int:
    if v - v != 0.0:  # inf or nan
        return 0
    r = round(v)
    return lo if r < lo else hi if r > hi else r


def _name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()


# ------------------------------------------------------------------------------------ stats


@dataclass
class EndpointStats(FrameCounters):
    """Per-vehicle counters (all monotonic): the frame counters of its socket, then the vehicle's.

    ``rx_messages`` counts the messages accepted by the vehicle (after the signing policy, including
    those routed to it), ``rx_invalid_datagrams`` the datagrams of which it accepted none."""

    rx_wrong_target: int = 0
    rx_routed_in: int = 0  # messages for this vehicle that arrived on another fleet vehicle's socket
    rx_routed_out: int = 0  # messages on this socket handed to other fleet vehicles (one per copy)
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    rx_replay: int = 0
    rx_dropped_overflow: int = 0  # receive queue full
    rx_dropped_link_cut: int = 0
    rx_unhandled: int = 0
    handler_errors: int = 0
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    commands: int = 0
    tx_messages: int = 0
    tx_bytes: int = 0
    tx_dropped_link_cut: int = 0
    tx_dropped_backpressure: int = 0
    tx_errors: int = 0
    step_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)

    @property
    def rx_rejected(self) -> int:
        return (self.rx_bad_data + self.rx_bad_crc + self.rx_truncated + self.rx_mavlink1
                + self.rx_unknown_msgid + self.rx_unsigned_rejected + self.rx_bad_signature + self.rx_replay)

    def summary(self) -> str:
        return (f"rx={self.rx_messages}/{self.rx_datagrams}dg bad={self.rx_invalid_datagrams}dg"
                f" crc={self.rx_bad_crc} v1={self.rx_mavlink1} junk={self.rx_bad_data}"
                f" target={self.rx_wrong_target} unsigned={self.rx_unsigned_rejected}"
                f" badsig={self.rx_bad_signature} overflow={self.rx_dropped_overflow}"
                f" cut_in={self.rx_dropped_link_cut} tx={self.tx_messages} cut_out={self.tx_dropped_link_cut}"
                f" errors={self.handler_errors + self.step_errors}")


#: What a :class:`VehicleLink` asks the fleet about messages that are not only for itself.
Router = _Router["VehicleLink"]


@dataclass
class FleetStats:
    steps: int = 0
    late_steps: int = 0
    skipped_steps: int = 0
    max_lag_s: float = 0.0
    routed_messages: int = 0  # messages delivered to a vehicle from another vehicle's socket
    vehicles: dict[int, EndpointStats] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "routed_messages": self.routed_messages,
            "late_steps": self.late_steps,
            "skipped_steps": self.skipped_steps,
            "max_lag_s": round(self.max_lag_s, 6),
            "vehicles": {str(k): v.as_dict() for k, v in self.vehicles.items()},
        }

    def summary(self) -> str:
        parts = [f"steps={self.steps} late={self.late_steps} skipped={self.skipped_steps}"
                 f" max_lag={self.max_lag_s * 1e3:.1f}ms routed={self.routed_messages}"]
        parts += [f"v{k}: {v.summary()}" for k, v in sorted(self.vehicles.items())]
        return " | ".join(parts)


# -------------------------------------------------------------------------------- scheduling


@dataclass
class _FaultEvent:
    t_s: float
    sysid: int
    param: str
    value: float | None  # None: restore the value saved by the paired injection
    pair: int


class FaultSchedule:
    """Scheduled parameter sets from the fleet file (``[[faults]]``), with optional restore."""

    def __init__(self, faults: Iterable[Any], sysids: Iterable[int]) -> None:
        self._sysids = list(sysids)
        events: list[_FaultEvent] = []
        for i, f in enumerate(faults):
            name = ParamStore().spec(f.param).name
            events.append(_FaultEvent(float(f.at_s), int(f.sysid), name, float(f.value), i))
            if f.restore_at_s is not None:
                events.append(_FaultEvent(float(f.restore_at_s), int(f.sysid), name, None, i))
        events.sort(key=lambda e: (e.t_s, e.value is not None))
        self._events = deque(events)
        self._saved: dict[tuple[int, int], float] = {}

    def __len__(self) -> int:
        return len(self._events)

    def due(self, t_s: float) -> list[tuple[int, str, float, str]]:
        """Pop the events due at ``t_s``: (sysid, param, value or restore marker...)."""
        out: list[tuple[int, str, float, str]] = []
        while self._events and self._events[0].t_s <= t_s + 1e-9:
            ev = self._events.popleft()
            targets = self._sysids if ev.sysid == 0 else [ev.sysid]
            for sid in targets:
                if ev.value is None:
                    if (ev.pair, sid) in self._saved:
                        out.append((sid, ev.param, self._saved.pop((ev.pair, sid)), "restore"))
                else:
                    out.append((sid, ev.param, ev.value, f"inject#{ev.pair}"))
        return out

    def remember(self, pair_label: str, sysid: int, previous: float) -> None:
        if pair_label.startswith("inject#"):
            self._saved[(int(pair_label[7:]), sysid)] = previous


# --------------------------------------------------------------------------------- the link


class VehicleLink:
    """One vehicle's MAVLink endpoint logic (no sockets): see the module docstring."""

    def __init__(
        self,
        vehicle: Any,
        *,
        home: pm.Home,
        stream_rates_hz: dict[int, float],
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
        self.router: Router | None = None
        self.wall_clock = wall_clock
        self.fleet_id = fleet_id
        self.uid, self.uid2 = vehicle_uid(fleet_id, self.sysid)
        self.param_burst = param_burst
        self.peer_timeout_s = peer_timeout_s
        self.max_peers = max_peers
        self.default_interval: dict[int, float] = {
            mid: (1.0 / hz if hz > 0 else math.inf) for mid, hz in stream_rates_hz.items()
        }
        for mid in STREAM_IDS:
            self.default_interval.setdefault(mid, math.inf)
        #: The streams some channel may be sending (finite default or any override), in STREAM_IDS
        #: order: the schedule loops over these only (None: recompute, see _scheduled_ids).
        self._active_ids: tuple[int, ...] | None = None
        # Output codec (signs when a key is given); the input parser holds no key: signatures are
        # verified by SigningPolicy so a forged frame cannot disturb the replay state.
        self.tx = pm.make_codec(self.sysid, pm.VEHICLE_COMPID, signing_key=signing_key, link_id=link_id)
        self.encoder = Encoder(self.tx)
        self.parser = DatagramParser(pm.make_codec(self.sysid, pm.VEHICLE_COMPID), self.stats,
                                     count_accepted=False)
        self.signing = (SigningPolicy(signing_key, strict=signing_strict, wall_clock=wall_clock)
                        if signing_key is not None else None)
        self.peers = PeerTable(outs, max_peers=max_peers, peer_timeout_s=peer_timeout_s)
        #: The live channel mapping of :attr:`peers` (outs first, then peers).
        self.channels: dict[Addr, Channel] = self.peers.channels
        self._param_queue: deque[tuple[Addr, int]] = deque()
        self._logged_types: set[str] = set()
        self._error_logs = 0
        self._last_expiry_s = 0.0
        self._t = 0.0
        self.load = 0.0  # fraction of a physics period spent on this vehicle (SYS_STATUS.load)
        #: Earliest stream deadline over all channels (-inf: recompute at the next tick).
        self._next_due = -math.inf
        self._fast: dict[int, Callable[[Any], bytes]] = {
            MSG_HEARTBEAT: self._frame_heartbeat,
            MSG_LOCAL_POSITION_NED: self._frame_local_position,
            MSG_GLOBAL_POSITION_INT: self._frame_global_position,
            MSG_ATTITUDE: self._frame_attitude,
            MSG_VFR_HUD: self._frame_vfr_hud,
            MSG_GPS_RAW_INT: self._frame_gps_raw_int,
            MSG_EXTENDED_SYS_STATE: self._frame_extended_sys_state,
        }
        self._handlers: dict[str, Callable[[Any, Channel, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_set_position_target_global_int,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "AUTOPILOT_VERSION_REQUEST": self._on_autopilot_version_request,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "SETUP_SIGNING": self._on_setup_signing,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }

    # ------------------------------------------------------------------------------ output

    @property
    def link_cut(self) -> bool:
        return bool(self.vehicle.link_cut)

    def _encode(self, msg: Any) -> bytes:
        return self.encoder.encode(msg)

    def set_sender(self, send: SendFn, can_send: Callable[[], bool] | None = None) -> None:
        """(Re)wire the output (the fleet hands over its transport's ``sendto`` once it is bound)."""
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

    def send_to(self, msg: Any, addrs: Iterable[Addr]) -> None:
        addrs = list(addrs)
        if not addrs:
            return
        if self.link_cut:
            self.stats.tx_dropped_link_cut += len(addrs)
            return
        self._deliver(self._encode(msg), addrs)

    def reply(self, msg: Any, ch: Channel) -> None:
        self.send_to(msg, (ch.addr,))

    def broadcast(self, msg: Any) -> None:
        self.send_to(msg, list(self.channels))

    # ------------------------------------------------------------------------------- input

    def _channel_for(self, addr: Addr, t: float) -> Channel:
        ch = self.peers.get(addr)
        if ch is None:
            ch, evicted = self.peers.add(addr, t)
            if evicted is not None:
                log.info("vehicle %d: forgetting peer %s:%d (peer table full)", self.sysid, *evicted.addr)
            self._next_due = -math.inf
            log.info("vehicle %d: new peer %s:%d", self.sysid, *addr)
        ch.last_seen_s = t
        return ch

    def handle_datagram(self, data: bytes, addr: Addr, t: float) -> None:
        """Parse one UDP datagram that arrived on this vehicle's socket (frames never span
        datagrams) and dispatch its messages; with a :attr:`router` (the fleet), messages for other
        fleet vehicles are handed to them (see :class:`Fleet`, "Routing")."""
        st = self.stats
        if self.link_cut:
            st.rx_datagrams += 1
            st.rx_bytes += len(data)
            st.rx_dropped_link_cut += 1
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

    def receive(self, msg: Any, addr: Addr, t: float, routed: bool = False) -> bool:
        """One well-formed MAVLink 2 message from ``addr``, for this vehicle: signing policy, peer
        bookkeeping, dispatch. ``routed``: it arrived on another fleet vehicle's socket, so this
        vehicle's link cut applies here (a datagram on its own socket was checked already)."""
        st = self.stats
        if routed:
            st.rx_routed_in += 1
            if self.link_cut:
                st.rx_dropped_link_cut += 1
                return False
        if not self._check_signing(msg):
            return False
        st.rx_messages += 1
        ch = self._channel_for(addr, t)
        ch.src_sysid, ch.src_compid = msg.get_srcSystem(), msg.get_srcComponent()
        self._dispatch(msg, ch, t)
        return True

    def _check_signing(self, msg: Any) -> bool:
        """This vehicle's signing policy (also for messages routed to it)."""
        if self.signing is None:
            return True
        verdict = self.signing.check(msg, require=self._signing_required())
        if verdict.accepted:
            return True
        st = self.stats
        if verdict is Verdict.UNSIGNED_REJECTED:
            st.rx_unsigned_rejected += 1
        elif verdict is Verdict.BAD_SIGNATURE:
            st.rx_bad_signature += 1
        else:
            st.rx_replay += 1
        return False

    def _signing_required(self) -> bool:
        try:
            return bool(self.vehicle.params.get(pm.SIGNING_REQUIRE))
        except (ParamError, KeyError):
            return True

    def _dispatch(self, msg: Any, ch: Channel, t: float) -> None:
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            self.stats.rx_wrong_target += 1
            return
        tc = getattr(msg, "target_component", None)
        if tc is not None and tc not in (0, pm.VEHICLE_COMPID) and ts == self.sysid:
            self.stats.rx_wrong_target += 1
            return
        mtype = msg.get_type()
        handler = self._handlers.get(mtype)
        if handler is None:
            if mtype not in _IGNORED_TYPES:
                self.stats.rx_unhandled += 1
                if mtype not in self._logged_types:
                    self._logged_types.add(mtype)
                    log.info("vehicle %d: ignoring unhandled message type %s (logged once)",
                             self.sysid, mtype)
            return
        try:
            handler(msg, ch, t)
        except Exception:
            self.stats.handler_errors += 1
            self._log_error(f"handler for {mtype} failed")

    def _log_error(self, what: str) -> None:
        self._error_logs += 1
        if self._error_logs <= 10 or self._error_logs % 1000 == 0:
            log.exception("vehicle %d: %s (error #%d, survived)", self.sysid, what, self._error_logs)

    # ----------------------------------------------------------------------------- handlers

    def _on_heartbeat(self, msg: Any, ch: Channel, t: float) -> None:
        src = msg.get_srcSystem()
        if src != self.sysid:
            self.vehicle.on_gcs_heartbeat(src, t)

    def _on_timesync(self, msg: Any, ch: Channel, t: float) -> None:
        if msg.tc1 == 0:
            self.reply(ml.MAVLink_timesync_message(int(t * 1e9), msg.ts1), ch)

    def _on_setup_signing(self, msg: Any, ch: Channel, t: float) -> None:
        if "SETUP_SIGNING" not in self._logged_types:
            self._logged_types.add("SETUP_SIGNING")
            log.warning("vehicle %d: SETUP_SIGNING over the air ignored: the key comes from the key file",
                        self.sysid)

    def _on_ftp(self, msg: Any, ch: Channel, t: float) -> None:
        # No MAVLink FTP: NAK at once (MAVProxy then fetches parameters with PARAM_REQUEST_LIST
        # instead of waiting for its FTP timeout). NAK payload: seq+1, session, opcode 129 (NAK),
        # size 1, req_opcode, burst 0, pad, offset 0, data[0] = error (10 FileNotFound, 7 Unknown).
        req = bytes(msg.payload)
        if len(req) < 12:
            return
        seq = int.from_bytes(req[0:2], "little")
        opcode = req[3]
        error = 10 if opcode in (4, 6, 13) else 7  # OpenFileRO/CreateFile/... -> FileNotFound
        payload = bytearray(251)
        payload[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        payload[2] = req[2]
        payload[3] = 129
        payload[4] = 1
        payload[5] = opcode
        payload[12] = error
        nak = ml.MAVLink_file_transfer_protocol_message(0, ch.src_sysid, ch.src_compid, list(payload))
        self.reply(nak, ch)

    def _on_mission_request_list(self, msg: Any, ch: Channel, t: float) -> None:
        # No mission storage: an empty mission (and fence/rally) so a GCS's download completes.
        self.reply(ml.MAVLink_mission_count_message(ch.src_sysid, ch.src_compid, 0,
                                                    getattr(msg, "mission_type", 0)), ch)

    def _on_autopilot_version_request(self, msg: Any, ch: Channel, t: float) -> None:
        self.reply(self._autopilot_version(), ch)

    # parameters ------------------------------------------------------------------------

    def _param_value(self, name: str) -> Any:
        params = self.vehicle.params
        spec = params.spec(name)
        ptype = ml.MAV_PARAM_TYPE_INT32 if spec.is_int else ml.MAV_PARAM_TYPE_REAL32
        return ml.MAVLink_param_value_message(
            spec.name.encode("ascii"), float(params.get(spec.name)), ptype, params.count,
            params.index(spec.name),
        )

    def _on_param_request_list(self, msg: Any, ch: Channel, t: float) -> None:
        self._param_queue = deque(e for e in self._param_queue if e[0] != ch.addr)
        self._param_queue.extend((ch.addr, i) for i in range(self.vehicle.params.count))

    def _on_param_request_read(self, msg: Any, ch: Channel, t: float) -> None:
        params = self.vehicle.params
        try:
            name = params.name_at(msg.param_index) if msg.param_index >= 0 else _name(msg.param_id)
            self.reply(self._param_value(name), ch)
        except ParamError:
            log.debug("vehicle %d: PARAM_REQUEST_READ for unknown %r/%d", self.sysid,
                      _name(msg.param_id), msg.param_index)

    def _on_param_set(self, msg: Any, ch: Channel, t: float) -> None:
        name = _name(msg.param_id)
        params = self.vehicle.params
        if name not in params:
            log.info("vehicle %d: PARAM_SET of unknown parameter %r ignored", self.sysid, name)
            return
        try:
            self.vehicle.set_param(name, float(msg.param_value), t)
        except ParamError as exc:
            log.info("vehicle %d: PARAM_SET rejected: %s", self.sysid, exc)
        # The stored value, changed or not, goes to every GCS (ArduPilot echoes the current value).
        self.broadcast(self._param_value(name))

    def _pump_params(self) -> None:
        for _ in range(min(self.param_burst, len(self._param_queue))):
            addr, i = self._param_queue.popleft()
            if addr in self.channels:
                self.send_to(self._param_value(self.vehicle.params.name_at(i)), (addr,))

    # modes and commands -----------------------------------------------------------------

    def _ack(self, ch: Channel, command: int, result: int) -> None:
        self.reply(ml.MAVLink_command_ack_message(command, result, 0, 0, ch.src_sysid, ch.src_compid), ch)

    def _set_mode(self, mode: int, t: float) -> int:
        try:
            m = pm.PlaneMode(int(mode))
        except ValueError:
            return ml.MAV_RESULT_DENIED
        if m not in pm.SUPPORTED_MODES:
            return ml.MAV_RESULT_DENIED
        return ml.MAV_RESULT_ACCEPTED if self.vehicle.set_mode(m, t) else ml.MAV_RESULT_FAILED

    def _on_set_mode(self, msg: Any, ch: Channel, t: float) -> None:
        if msg.base_mode & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self._set_mode(msg.custom_mode, t)
        else:
            result = ml.MAV_RESULT_DENIED
        # ArduPilot acknowledges SET_MODE with a COMMAND_ACK whose command is the message id.
        self._ack(ch, ml.MAVLINK_MSG_ID_SET_MODE, result)

    def _on_command_long(self, msg: Any, ch: Channel, t: float) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(ch, t, msg.command, p, frame=None)

    def _on_command_int(self, msg: Any, ch: Channel, t: float) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(ch, t, msg.command, p, frame=msg.frame)

    def _command(self, ch: Channel, t: float, command: int, p: tuple[float, ...], frame: int | None) -> None:
        self.stats.commands += 1
        follow_up: Any = None
        if command == ml.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                result = ml.MAV_RESULT_DENIED
            else:
                result = ml.MAV_RESULT_ACCEPTED if self.vehicle.arm(p[0] == 1.0, t) else ml.MAV_RESULT_FAILED
        elif command == ml.MAV_CMD_DO_SET_MODE:
            if int(p[0]) & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and math.isfinite(p[1]):
                result = self._set_mode(int(p[1]), t)
            else:
                result = ml.MAV_RESULT_DENIED
        elif command == ml.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self._set_mode(pm.PlaneMode.RTL, t)
        elif command == ml.MAV_CMD_NAV_LOITER_UNLIM:
            result = self._set_mode(pm.PlaneMode.LOITER, t)
        elif command == ml.MAV_CMD_DO_REPOSITION:
            result = self._reposition(p, frame, t)
        elif command == ml.MAV_CMD_DO_CHANGE_SPEED:
            speed = p[1]
            if not math.isfinite(speed):
                result = ml.MAV_RESULT_DENIED
            elif speed < 0:  # -1 / -2: no change
                result = ml.MAV_RESULT_ACCEPTED
            elif speed == 0:
                result = ml.MAV_RESULT_DENIED
            else:
                result = ml.MAV_RESULT_ACCEPTED if self.vehicle.change_speed(speed) else ml.MAV_RESULT_DENIED
        elif command == ml.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(ch, p[0], p[1], t)
        elif command == ml.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid in STREAM_IDS:
                iv = self._interval(ch, mid)
                us = -1 if math.isinf(iv) else round(iv * 1e6)
            else:
                us = 0
            follow_up = ml.MAVLink_message_interval_message(mid & 0xFFFF, us)
            result = ml.MAV_RESULT_ACCEPTED
        elif command == ml.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid in REQUESTABLE_IDS:
                follow_up = self._build(mid, self.vehicle.telemetry(), t) or None
                result = ml.MAV_RESULT_ACCEPTED if follow_up is not None else ml.MAV_RESULT_FAILED
            else:
                result = ml.MAV_RESULT_UNSUPPORTED
        elif command == ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            follow_up = self._autopilot_version()
            result = ml.MAV_RESULT_ACCEPTED
        else:
            result = ml.MAV_RESULT_UNSUPPORTED
        self._ack(ch, command, result)
        if follow_up is not None:
            for m in follow_up if isinstance(follow_up, list) else [follow_up]:
                self.reply(m, ch)

    def _reposition(self, p: tuple[float, ...], frame: int | None, t: float) -> int:
        speed, flags = p[0], p[1]
        tel = self.vehicle.telemetry()
        cur_n, cur_e = float(tel.pos_ned_m[0]), float(tel.pos_ned_m[1])
        x, y, z = p[4], p[5], p[6]
        if frame is None:
            # COMMAND_LONG: param5/6 latitude/longitude in degrees (degE7 tolerated), param7 altitude
            # relative to home.
            if not (math.isfinite(x) and math.isfinite(y)):
                lat = lon = None
            else:
                lat = x * 1e-7 if abs(x) > 90.0 else x
                lon = y * 1e-7 if abs(y) > 180.0 else y
            relative = True
        else:
            if frame in (ml.MAV_FRAME_GLOBAL, ml.MAV_FRAME_GLOBAL_INT):
                relative = False
            elif frame in (ml.MAV_FRAME_GLOBAL_RELATIVE_ALT, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                relative = True
            else:
                return ml.MAV_RESULT_DENIED
            if int(x) == _INT32_MAX or int(y) == _INT32_MAX or (x == 0 and y == 0):
                lat = lon = None
            else:
                lat, lon = pm.e7_to_deg(int(x)), pm.e7_to_deg(int(y))
        if lat is not None and lon is not None:
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return ml.MAV_RESULT_DENIED
            n, e, _ = pm.global_to_ned(self.home, lat, lon, None)
        else:
            n, e = cur_n, cur_e
        alt: float | None = None
        if math.isfinite(z):
            alt = float(z) if relative else float(z) - self.home.alt_m
        if math.isfinite(speed) and speed > 0 and not self.vehicle.change_speed(speed):
            return ml.MAV_RESULT_DENIED
        if (int(flags) if math.isfinite(flags) else 0) & ml.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE \
                and int(self.vehicle.mode) != pm.PlaneMode.GUIDED \
                and not self.vehicle.set_mode(pm.PlaneMode.GUIDED, t):
            return ml.MAV_RESULT_FAILED
        ok = self.vehicle.reposition(n, e, alt, t)
        return ml.MAV_RESULT_ACCEPTED if ok else ml.MAV_RESULT_FAILED

    # streams ---------------------------------------------------------------------------

    def _interval(self, ch: Channel, mid: int) -> float:
        iv = ch.overrides.get(mid)
        return self.default_interval.get(mid, math.inf) if iv is None else iv

    def _set_message_interval(self, ch: Channel, p_mid: float, p_us: float, t: float) -> int:
        if not (math.isfinite(p_mid) and math.isfinite(p_us)):
            return ml.MAV_RESULT_DENIED
        mid, us = int(p_mid), int(p_us)
        if mid not in STREAM_IDS:
            return ml.MAV_RESULT_DENIED
        if us == 0:
            ch.overrides.pop(mid, None)
        elif us < 0:
            ch.overrides[mid] = math.inf
        else:
            ch.overrides[mid] = us * 1e-6
        ch.due[mid] = t  # (re)start the stream now
        self._next_due = -math.inf
        self._active_ids = None
        return ml.MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, msg: Any, ch: Channel, t: float) -> None:
        group = DATA_STREAM_GROUPS.get(msg.req_stream_id)
        if group is None:
            return
        rate = msg.req_message_rate if msg.start_stop else 0
        for mid in group:
            ch.overrides[mid] = (1.0 / rate) if rate > 0 else math.inf
            ch.due[mid] = t
        self._next_due = -math.inf
        self._active_ids = None

    # setpoints -------------------------------------------------------------------------

    def _setpoint(self, sp: Any, t: float) -> None:
        if self.vehicle.on_setpoint(sp, t):
            self.stats.setpoints_accepted += 1
        else:
            self.stats.setpoints_rejected += 1

    def _make_setpoint(self, mask: int, pos: tuple[float, float, float], vel: tuple[float, float, float],
                       acc: tuple[float, float, float], yaw: float) -> Any:
        from vehicle_sim.vehicle import Setpoint

        use_yaw = not (mask & pm.PositionTargetTypemask.YAW_IGNORE) and math.isfinite(yaw)
        return Setpoint(
            pos_ned_m=pos if pm.uses_position(mask) else None,
            vel_ned_mps=vel if pm.uses_velocity(mask) else None,
            acc_ned_mps2=acc if pm.uses_acceleration(mask) else None,
            yaw_rad=yaw if use_yaw else None,
        )

    def _on_set_position_target_local_ned(self, msg: Any, ch: Channel, t: float) -> None:
        if msg.coordinate_frame != ml.MAV_FRAME_LOCAL_NED:
            self.stats.setpoints_rejected += 1
            return
        mask = int(msg.type_mask)
        sp = self._make_setpoint(mask, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz),
                                 (msg.afx, msg.afy, msg.afz), msg.yaw)
        self._setpoint(sp, t)

    def _on_set_position_target_global_int(self, msg: Any, ch: Channel, t: float) -> None:
        if msg.coordinate_frame in (ml.MAV_FRAME_GLOBAL, ml.MAV_FRAME_GLOBAL_INT):
            down = self.home.alt_m - msg.alt
        elif msg.coordinate_frame in (ml.MAV_FRAME_GLOBAL_RELATIVE_ALT, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            down = -msg.alt
        else:
            self.stats.setpoints_rejected += 1
            return
        n, e, _ = pm.global_to_ned(self.home, pm.e7_to_deg(msg.lat_int), pm.e7_to_deg(msg.lon_int), None)
        mask = int(msg.type_mask)
        sp = self._make_setpoint(mask, (n, e, down), (msg.vx, msg.vy, msg.vz),
                                 (msg.afx, msg.afy, msg.afz), msg.yaw)
        self._setpoint(sp, t)

    # ----------------------------------------------------------------------- message builders

    def _autopilot_version(self) -> Any:
        return ml.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, list(b"frftcsim"), [0] * 8, [0] * 8, 0, 0,
            self.uid, self.uid2,
        )

    def _heartbeat(self, tel: Any) -> Any:
        status = ml.MAV_STATE_CRITICAL if getattr(tel, "failsafe", False) else ml.MAV_STATE_ACTIVE
        return ml.MAVLink_heartbeat_message(
            ml.MAV_TYPE_FIXED_WING, ml.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode_for(tel.mode, tel.armed),
            int(tel.mode), status, 3,
        )

    def _build(self, mid: int, tel: Any, t: float) -> Any:
        """The message ``mid`` from a telemetry sample, a list for multi-message streams, or None."""
        ms = int(tel.t_s * 1000) & 0xFFFFFFFF
        n, e, d = (float(v) for v in tel.pos_ned_m)
        vn, ve, vd = (float(v) for v in tel.vel_ned_mps)
        if mid == MSG_HEARTBEAT:
            return self._heartbeat(tel)
        if mid == MSG_LOCAL_POSITION_NED:
            return ml.MAVLink_local_position_ned_message(ms, n, e, d, vn, ve, vd)
        if mid == MSG_GLOBAL_POSITION_INT:
            lat, lon, alt = pm.ned_to_global(self.home, n, e, d)
            hdg = _clamp_int(float(tel.heading_deg) * 100.0, -(2**31), 2**31) % 36000
            return ml.MAVLink_global_position_int_message(
                ms, pm.deg_to_e7(lat), pm.deg_to_e7(lon), _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
                _clamp_int(-d * 1000.0, -(2**31), 2**31 - 1), _clamp_int(vn * 100, -32768, 32767),
                _clamp_int(ve * 100, -32768, 32767), _clamp_int(vd * 100, -32768, 32767), hdg,
            )
        if mid == MSG_ATTITUDE:
            return ml.MAVLink_attitude_message(ms, float(tel.roll_rad), float(tel.pitch_rad),
                                               pm.wrap_pi(float(tel.yaw_rad)), 0.0, 0.0,
                                               float(tel.yawspeed_radps))
        if mid == MSG_VFR_HUD:
            return ml.MAVLink_vfr_hud_message(
                float(tel.airspeed_mps), float(tel.groundspeed_mps),
                _clamp_int(float(tel.heading_deg), -(2**15), 2**15) % 360,
                _clamp_int(float(tel.throttle_pct), 0, 100), self.home.alt_m - d, -vd,
            )
        if mid == MSG_SYS_STATUS:
            st = self.stats
            total = max(1, st.rx_datagrams)
            drop = _clamp_int(10000.0 * st.rx_invalid_datagrams / total, 0, 10000)
            return ml.MAVLink_sys_status_message(
                # GEOFENCE healthy (no fence, never breached: MAVProxy says "fence breach" otherwise)
                _SENSORS, _SENSORS, _SENSORS | ml.MAV_SYS_STATUS_GEOFENCE,
                _clamp_int(self.load * 1000.0, 0, 1000), BATTERY_MV, BATTERY_CURRENT_CA,
                BATTERY_REMAINING_PCT, drop, min(st.rx_rejected, 65535), 0, 0, 0, 0,
            )
        if mid == MSG_SYSTEM_TIME:
            return ml.MAVLink_system_time_message(int(self.wall_clock() * 1e6), ms)
        if mid == MSG_POSITION_TARGET_LOCAL_NED:
            return self._position_target(tel, ms)
        if mid == MSG_NAMED_VALUE_FLOAT:
            return [ml.MAVLink_named_value_float_message(ms, name, float(v)) for name, v in (
                (b"THRUST", tel.thrust_n), (b"THR_CMD", tel.thrust_cmd_n),
                (b"BETA", tel.beta_rad), (b"BETA_CMD", tel.beta_cmd_rad),
            )]
        if mid == MSG_AUTOPILOT_VERSION:
            return self._autopilot_version()
        if mid == MSG_HOME_POSITION:
            h = self.home
            return ml.MAVLink_home_position_message(
                pm.deg_to_e7(h.lat_deg), pm.deg_to_e7(h.lon_deg), round(h.alt_m * 1000),
                0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.wall_clock() * 1e6),
            )
        if mid == MSG_GPS_RAW_INT:
            return ml.MAVLink_gps_raw_int_message(*self._gps_raw_fields(tel))
        if mid == MSG_EXTENDED_SYS_STATE:
            return ml.MAVLink_extended_sys_state_message(VTOL_STATE, LANDED_STATE)
        return None

    def _gps_raw_fields(self, tel: Any) -> tuple[int, ...]:
        """GPS_RAW_INT fields (constructor order): the position of GLOBAL_POSITION_INT (same home
        conversion), groundspeed (cm/s) and course over ground from the NED velocity (cdeg,
        UINT16_MAX when not moving), the receiver constants above."""
        n, e, d = tel.pos_ned_m
        vn, ve = float(tel.vel_ned_mps[0]), float(tel.vel_ned_mps[1])
        lat, lon, alt = pm.ned_to_global(self.home, float(n), float(e), float(d))
        alt_mm = _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1)
        moving = vn * vn + ve * ve > 0.01  # > 0.1 m/s
        cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000 if moving else 65535
        return (int(tel.t_s * 1e6), GPS_FIX_TYPE, round(lat * 1e7), round(lon * 1e7), alt_mm, GPS_EPH,
                GPS_EPV, _clamp_int(float(tel.groundspeed_mps) * 100.0, 0, 65534), cog, GPS_SATELLITES,
                alt_mm, GPS_H_ACC_MM, GPS_V_ACC_MM, GPS_VEL_ACC_MMPS, 0, 0)

    def _position_target(self, tel: Any, ms: int) -> Any:
        sp = tel.setpoint
        if sp is None:
            return None
        T = pm.PositionTargetTypemask
        mask = int(T.YAW_RATE_IGNORE)
        pos = vel = acc = (0.0, 0.0, 0.0)
        if sp.pos_ned_m is None:
            mask |= T.X_IGNORE | T.Y_IGNORE | T.Z_IGNORE
        else:
            pos = tuple(float(v) for v in sp.pos_ned_m)  # type: ignore[assignment]
        if sp.vel_ned_mps is None:
            mask |= T.VX_IGNORE | T.VY_IGNORE | T.VZ_IGNORE
        else:
            vel = tuple(float(v) for v in sp.vel_ned_mps)  # type: ignore[assignment]
        if sp.acc_ned_mps2 is None:
            mask |= T.AX_IGNORE | T.AY_IGNORE | T.AZ_IGNORE
        else:
            acc = tuple(float(v) for v in sp.acc_ned_mps2)  # type: ignore[assignment]
        yaw = 0.0
        if sp.yaw_rad is None:
            mask |= T.YAW_IGNORE
        else:
            yaw = float(sp.yaw_rad)
        return ml.MAVLink_position_target_local_ned_message(
            ms, ml.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, yaw, 0.0
        )

    # --------------------------------------------------------------------------------- tick

    def step(self, t: float) -> None:
        """Physics step at fleet time ``t`` (events become STATUSTEXT)."""
        self._t = t
        try:
            events = self.vehicle.step(t, self.dt)
        except Exception:
            self.stats.step_errors += 1
            self._log_error("physics step failed")
            return
        for ev in events or ():
            text = str(ev.text).encode("utf-8", errors="replace")[:50]
            log.info("vehicle %d: t=%.2f %s: %s", self.sysid, ev.t_s, ev.kind, ev.text)
            self.broadcast(ml.MAVLink_statustext_message(int(ev.severity), text))

    def _stream_phase(self, iv: float) -> float:
        """Per-vehicle offset of a new stream's deadlines (< 10 physics steps; HEARTBEAT's first
        frame still goes out at once, so a vehicle is detected without delay).

        The vehicles of a fleet are spread over up to ``_PHASE_SPREAD_STEPS`` physics steps of the
        stream's interval, so the fleet's telemetry load is even over the steps: no burst of N
        position frames every other step, nor of N HEARTBEAT/SYS_STATUS frames once a second.
        """
        steps = min(int(iv / self.dt + 1e-6), _PHASE_SPREAD_STEPS) if math.isfinite(iv) else 0
        return ((self.sysid - 1) % steps) * self.dt if steps > 1 else 0.0

    def send_telemetry(self, t: float) -> None:
        """Send every stream that is due on some channel at ``t`` (each message encoded once)."""
        if t - self._last_expiry_s >= 1.0:
            self._last_expiry_s = t
            self._expire_peers(t)
        eps = 1e-6
        if t + eps >= self._next_due:
            self._send_due_streams(t, eps)
        if self._param_queue:
            self._pump_params()

    def _send_due_streams(self, t: float, eps: float) -> None:
        self.encoder.refresh_timestamp(self.wall_clock())
        tel = None
        out: dict[Addr, list[bytes]] | None = {} if self.coalesce else None
        inf = math.inf
        next_due = inf
        channels = self.channels.values()
        active = self._active_ids
        if active is None:
            active = self._active_ids = self._scheduled_ids()
        for mid in active:
            default = self.default_interval[mid]
            due_addrs: list[Addr] = []
            for ch in channels:
                iv = ch.overrides.get(mid, default)
                if iv == inf:
                    continue
                due = ch.due
                nd = due.get(mid)
                if nd is None:  # a new stream: HEARTBEAT at once, then all on this vehicle's phase
                    phase = self._stream_phase(iv)
                    nd = due[mid] = t - phase if mid == MSG_HEARTBEAT else t + phase
                if t + eps >= nd:
                    due_addrs.append(ch.addr)
                    nd += iv
                    if nd <= t + eps:
                        nd = t + iv
                    due[mid] = nd
                if nd < next_due:
                    next_due = nd
            if not due_addrs:
                continue
            if self.link_cut:
                self.stats.tx_dropped_link_cut += len(due_addrs)
                continue
            if tel is None:
                tel = self.vehicle.telemetry()
            fast = self._fast.get(mid)
            if fast is not None:
                bufs = [fast(tel)]
            else:
                built = self._build(mid, tel, t)
                if built is None:
                    continue
                bufs = [self._encode(m) for m in (built if isinstance(built, list) else [built])]
            if out is None:
                for buf in bufs:
                    self._deliver(buf, due_addrs)
                continue
            for addr in due_addrs:
                pend = out.get(addr)
                if pend is None:
                    out[addr] = list(bufs)
                else:
                    pend += bufs
        self._next_due = next_due
        if out:
            for addr, bufs in out.items():
                self._deliver_coalesced(bufs, addr)

    def _scheduled_ids(self) -> tuple[int, ...]:
        """The streams with a finite interval by default or in some channel's overrides (a stale
        override of a forgotten channel only costs a skipped loop iteration)."""
        inf = math.inf
        return tuple(mid for mid in STREAM_IDS if self.default_interval[mid] != inf
                     or any(ch.overrides.get(mid, inf) != inf for ch in self.channels.values()))

    def _deliver_coalesced(self, bufs: list[bytes], addr: Addr) -> None:
        """The frames in as few datagrams as fit ``_DATAGRAM_MAX`` bytes (frames never split)."""
        start, size = 0, 0
        for i, b in enumerate(bufs):
            if size and size + len(b) > _DATAGRAM_MAX:
                self._deliver(b"".join(bufs[start:i]), (addr,), i - start)
                start, size = i, 0
            size += len(b)
        rest = bufs[start:]
        self._deliver(rest[0] if len(rest) == 1 else b"".join(rest), (addr,), len(rest))

    # fast frames (FrameEncoder: the bytes of _build(...) + _encode, without message objects) ----

    def _frame(self, enc: pm.FrameEncoder, *fields: float) -> bytes:
        return self.encoder.frame(enc, *fields)

    def _frame_heartbeat(self, tel: Any) -> bytes:
        status = ml.MAV_STATE_CRITICAL if getattr(tel, "failsafe", False) else ml.MAV_STATE_ACTIVE
        return self._frame(_ENC_HEARTBEAT, ml.MAV_TYPE_FIXED_WING, ml.MAV_AUTOPILOT_ARDUPILOTMEGA,
                           base_mode_for(tel.mode, tel.armed), int(tel.mode), status, 3)

    def _frame_local_position(self, tel: Any) -> bytes:
        n, e, d = tel.pos_ned_m
        vn, ve, vd = tel.vel_ned_mps
        return self._frame(_ENC_LOCAL_POSITION_NED, int(tel.t_s * 1000) & 0xFFFFFFFF,
                           float(n), float(e), float(d), float(vn), float(ve), float(vd))

    def _frame_global_position(self, tel: Any) -> bytes:
        n, e, d = tel.pos_ned_m
        vn, ve, vd = tel.vel_ned_mps
        lat, lon, alt = pm.ned_to_global(self.home, float(n), float(e), float(d))
        hdg = _clamp_int(float(tel.heading_deg) * 100.0, -(2**31), 2**31) % 36000
        return self._frame(
            _ENC_GLOBAL_POSITION_INT, int(tel.t_s * 1000) & 0xFFFFFFFF, round(lat * 1e7), round(lon * 1e7),
            _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1), _clamp_int(-d * 1000.0, -(2**31), 2**31 - 1),
            _clamp_int(vn * 100, -32768, 32767), _clamp_int(ve * 100, -32768, 32767),
            _clamp_int(vd * 100, -32768, 32767), hdg,
        )

    def _frame_attitude(self, tel: Any) -> bytes:
        return self._frame(_ENC_ATTITUDE, int(tel.t_s * 1000) & 0xFFFFFFFF, float(tel.roll_rad),
                           float(tel.pitch_rad), pm.wrap_pi(float(tel.yaw_rad)), 0.0, 0.0,
                           float(tel.yawspeed_radps))

    def _frame_vfr_hud(self, tel: Any) -> bytes:
        d = float(tel.pos_ned_m[2])
        vd = float(tel.vel_ned_mps[2])
        return self._frame(_ENC_VFR_HUD, float(tel.airspeed_mps), float(tel.groundspeed_mps),
                           _clamp_int(float(tel.heading_deg), -(2**15), 2**15) % 360,
                           _clamp_int(float(tel.throttle_pct), 0, 100), self.home.alt_m - d, -vd)

    def _frame_gps_raw_int(self, tel: Any) -> bytes:
        return self._frame(_ENC_GPS_RAW_INT, *self._gps_raw_fields(tel))

    def _frame_extended_sys_state(self, tel: Any) -> bytes:
        return self._frame(_ENC_EXTENDED_SYS_STATE, VTOL_STATE, LANDED_STATE)

    def tick(self, t: float) -> None:
        self.step(t)
        try:
            self.send_telemetry(t)
        except Exception:
            self.stats.step_errors += 1
            self._log_error("telemetry failed")

    def _expire_peers(self, t: float) -> None:
        for ch in self.peers.expire(t):
            log.info("vehicle %d: peer %s:%d silent for %.0f s, forgotten", self.sysid, *ch.addr,
                     self.peer_timeout_s)

    # ------------------------------------------------------------------------------- control

    def set_param_local(self, name: str, value: float, t: float) -> float:
        """Out-of-band parameter set (fault schedule, control port, SIGUSR1): never touches the link."""
        return float(self.vehicle.set_param(name, value, t))


# -------------------------------------------------------------------------------- asyncio glue


class FleetError(RuntimeError):
    """The fleet could not start (e.g. a port already in use)."""


def _not_bound(data: bytes, addr: Addr) -> None:
    raise OSError("vehicle socket not bound yet")


class ControlProtocol(asyncio.DatagramProtocol):
    """Loopback-only plain-text control port (not MAVLink), one command per datagram:

    ``ping`` -> ``pong``; ``set SYSID|* NAME VALUE`` -> ``ok SYSID NAME STORED``;
    ``get SYSID NAME`` -> ``ok SYSID NAME VALUE``; ``restore [SYSID]`` -> SIM_LINK_CUT = 0;
    ``cut SYSID`` -> SIM_LINK_CUT = 1; ``stats`` -> JSON of :class:`FleetStats`; ``ports`` -> JSON.
    Errors answer ``error <reason>``. Datagrams from non-loopback senders are ignored.
    """

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Any) -> None:
        from vehicle_sim.config import is_loopback_host

        if self.transport is None or not is_loopback_host(addr[0]):
            return
        try:
            reply = self.fleet.control_command(data.decode("utf-8", errors="replace").strip())
        except Exception as exc:  # a bad command never stops the fleet
            reply = f"error {exc}"
        self.transport.sendto(reply.encode("utf-8")[:65000], addr)


class _Shutdown(Exception):
    pass


class Fleet:
    """The whole fleet in one asyncio process: see the module docstring.

    Routing (the fleet is one process, so it routes like mavlink-router / ArduPilot's MAVLink
    routing between its vehicles' sockets). A tool on the merged port (a configured ``out``, e.g.
    MAVProxy/QGC/MAVSDK listening on udpin 127.0.0.1:14550) hears every vehicle but replies only to
    the socket it heard last, so its messages land on arbitrary vehicles' sockets:

    * a message whose ``target_system`` is another fleet vehicle is delivered to that vehicle,
      whatever socket it arrived on (and whoever sent it), as if received on that vehicle's own
      link: its link cut and signing policy apply, the sender becomes (or refreshes) a peer of
      that vehicle -- no new channel, hence no duplicate stream, when the sender is already an
      ``out`` -- and the reply goes out from that vehicle's socket to the sender's address;
    * an untargeted message (no ``target_system``, e.g. a GCS HEARTBEAT, or ``target_system`` 0)
      from a merged-port sender (its address is a configured ``out``) is delivered to every
      vehicle, so GCS heartbeats over the merged port feed every vehicle's FS_GCS failsafe. A
      broadcast request (PARAM_REQUEST_LIST with target 0...) is then answered by every vehicle,
      as through a real router. Broadcasts from other senders (a client on one vehicle's own port)
      stay with that vehicle: a per-vehicle port does not turn its client into a fleet-wide peer;
    * a target that is not a fleet vehicle is counted ``rx_wrong_target`` on the receiving vehicle,
      and a datagram on a vehicle whose link is cut is dropped there (its radio is down).

    Counted in :class:`EndpointStats` (``rx_routed_out`` on the receiving vehicle, ``rx_routed_in``
    on the target) and :attr:`FleetStats.routed_messages`.
    """

    RX_QUEUE = 4096
    TX_BUFFER_LIMIT = 1 << 20
    RCVBUF = 1 << 20

    def __init__(
        self,
        config: Any,
        *,
        signing_key: bytes | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        sleep: Callable[[float], Awaitable[Any]] = asyncio.sleep,
        vehicles: list[Any] | None = None,
    ) -> None:
        self.config = config
        self.signing_key = signing_key
        self.clock = clock
        self.wall_clock = wall_clock
        self._sleep = sleep
        self.dt = 1.0 / float(config.physics_hz)
        self.home: pm.Home = config.home.to_home()
        self.vehicles = vehicles if vehicles is not None else self._make_vehicles()
        self.sysids = [int(v.sysid) for v in self.vehicles]
        self.faults = FaultSchedule(config.faults, self.sysids)
        self.links: list[VehicleLink] = []
        self.ports: list[int] = []
        self.control_port: int | None = None
        self.sched: DeadlineScheduler | None = None
        self.stats = FleetStats()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._by_sysid: dict[int, VehicleLink] = {}
        self._merged: frozenset[Addr] = frozenset()
        self._t0 = 0.0

    # -------------------------------------------------------------------------- set-up

    def _make_vehicles(self) -> list[Any]:
        from vehicle_sim.vehicle import SimVehicle, line_formation

        cfg = self.config
        states = line_formation(cfg.count, spacing_m=cfg.formation.spacing_m,
                                heading_deg=cfg.formation.heading_deg)
        vehicles = []
        mode = pm.mode_from_name(cfg.formation.mode)
        for i, state in enumerate(states, start=1):
            overrides = {pm.SYSID_THISMAV: float(i)}
            if self.signing_key is not None:
                overrides[pm.SIGNING_REQUIRE] = 1.0
            overrides.update(cfg.params_for(i))
            v = SimVehicle(i, params=ParamStore(overrides), initial=state, t0_s=0.0)
            v.set_mode(mode, 0.0)
            if cfg.formation.armed:
                v.arm(True, 0.0)
            vehicles.append(v)
        return vehicles

    def stream_rates(self) -> dict[int, float]:
        r = self.config.telemetry
        return {
            MSG_HEARTBEAT: r.heartbeat_hz,
            MSG_LOCAL_POSITION_NED: r.local_position_hz,
            MSG_GLOBAL_POSITION_INT: r.global_position_hz,
            MSG_ATTITUDE: r.attitude_hz,
            MSG_VFR_HUD: r.vfr_hud_hz,
            MSG_SYS_STATUS: r.sys_status_hz,
            MSG_SYSTEM_TIME: r.system_time_hz,
            MSG_POSITION_TARGET_LOCAL_NED: r.position_target_hz,
            MSG_NAMED_VALUE_FLOAT: r.named_value_hz,
            MSG_GPS_RAW_INT: r.gps_raw_hz,
            MSG_EXTENDED_SYS_STATE: r.extended_sys_state_hz,
            **{mid: 0.0 for mid in _ON_REQUEST_IDS},
        }

    def now(self) -> float:
        """Fleet time (s since start) for inbound messages."""
        return self.clock() - self._t0

    # ------------------------------------------------------------------------- control

    def request_stop(self) -> None:
        """Thread-safe stop request."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(stop.set)

    def link(self, sysid: int) -> VehicleLink:
        for lk in self.links:
            if lk.sysid == sysid:
                return lk
        raise KeyError(f"no vehicle with sysid {sysid}")

    def restore_links(self, sysid: int | None = None) -> list[int]:
        """Out-of-band restoration of cut links (SIGUSR1, control port): SIM_LINK_CUT = 0."""
        restored = []
        for lk in self.links:
            if (sysid is None or lk.sysid == sysid) and lk.link_cut:
                lk.set_param_local(pm.SIM_LINK_CUT, 0.0, self.now())
                restored.append(lk.sysid)
        if restored:
            log.warning("link restored out of band for vehicle(s) %s", restored)
        return restored

    def control_command(self, line: str) -> str:
        words = line.split()
        if not words:
            return "error empty command"
        cmd = words[0].lower()
        if cmd == "ping":
            return "pong"
        if cmd == "stats":
            return json.dumps(self.collect_stats().as_dict())
        if cmd == "ports":
            return json.dumps({"vehicles": dict(zip(self.sysids, self.ports, strict=False)),
                               "control": self.control_port})
        if cmd == "restore":
            sid = int(words[1]) if len(words) > 1 else None
            return "ok " + " ".join(str(s) for s in self.restore_links(sid))
        if cmd == "cut" and len(words) == 2:
            lk = self.link(int(words[1]))
            lk.set_param_local(pm.SIM_LINK_CUT, 1.0, self.now())
            return f"ok {lk.sysid} {pm.SIM_LINK_CUT} 1"
        if cmd == "set" and len(words) == 4:
            targets = self.links if words[1] == "*" else [self.link(int(words[1]))]
            out = []
            for lk in targets:
                try:
                    v = lk.set_param_local(words[2], float(words[3]), self.now())
                except ParamError as exc:
                    return f"error {exc}"
                out.append(f"{lk.sysid} {lk.vehicle.params.spec(words[2]).name} {v:g}")
            return "ok " + "; ".join(out)
        if cmd == "get" and len(words) == 3:
            lk = self.link(int(words[1]))
            try:
                spec = lk.vehicle.params.spec(words[2])
            except ParamError as exc:
                return f"error {exc}"
            return f"ok {lk.sysid} {spec.name} {lk.vehicle.params.get(spec.name):g}"
        return f"error unknown command {line!r}"

    # --------------------------------------------------------------------------- routing

    def route_targeted(self, src: VehicleLink, msg: Any, addr: Addr, t: float, target: int) -> bool:
        """Deliver ``msg`` (arrived on ``src``'s socket) to fleet vehicle ``target``; False if none."""
        dst = self._by_sysid.get(target)
        if dst is None:
            return False
        src.stats.rx_routed_out += 1
        self.stats.routed_messages += 1
        dst.receive(msg, addr, t, routed=True)
        return True

    def fans_out(self, addr: Addr) -> bool:
        """True for a merged-port sender (its address is a configured ``out``)."""
        return addr in self._merged

    def route_broadcast(self, src: VehicleLink, msg: Any, addr: Addr, t: float) -> None:
        """Deliver an untargeted ``msg`` from a merged-port sender to every other fleet vehicle."""
        for dst in self.links:
            if dst is not src:
                src.stats.rx_routed_out += 1
                self.stats.routed_messages += 1
                dst.receive(msg, addr, t, routed=True)

    def collect_stats(self) -> FleetStats:
        s = self.stats
        if self.sched is not None:
            s.steps, s.late_steps = self.sched.steps, self.sched.late
            s.skipped_steps, s.max_lag_s = self.sched.skipped, self.sched.max_lag
        s.vehicles = {lk.sysid: lk.stats for lk in self.links}
        return s

    # ----------------------------------------------------------------------------- run

    async def run(self, stop: asyncio.Event | None = None,
                  on_ready: Callable[[Fleet], None] | None = None) -> FleetStats:
        """Bind, run until ``stop`` is set (or ``duration_s`` passes), close everything; stats."""
        cfg = self.config
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._stop = stop if stop is not None else asyncio.Event()
        outs = cfg.out_addresses()
        self._merged = frozenset(outs)
        endpoints: list[UdpEndpoint] = []
        transports: list[asyncio.BaseTransport] = []
        frozen = False
        try:
            for i, vehicle in enumerate(self.vehicles, start=1):
                port = cfg.base_port + i - 1 if cfg.base_port else 0
                link = VehicleLink(
                    vehicle, home=self.home, stream_rates_hz=self.stream_rates(), send=_not_bound, outs=outs,
                    fleet_id=cfg.fleet_id, physics_dt_s=self.dt, signing_key=self.signing_key,
                    signing_strict=cfg.signing_strict, param_burst=cfg.telemetry.param_burst,
                    peer_timeout_s=cfg.peer_timeout_s, max_peers=cfg.max_peers, wall_clock=self.wall_clock,
                    link_id=i & 0xFF, coalesce=cfg.telemetry.coalesce,
                )
                try:
                    ep = await open_udp(cfg.bind, port, queue_size=self.RX_QUEUE, counters=link.stats,
                                        rcvbuf=self.RCVBUF, tx_buffer_limit=self.TX_BUFFER_LIMIT)
                except UdpBindError as exc:
                    raise FleetError(f"vehicle {i}: {exc}") from exc
                endpoints.append(ep)
                link.set_sender(ep.sendto, ep.can_send)
                link.router = self
                self._by_sysid[link.sysid] = link
                self.links.append(link)
                self.ports.append(ep.local_port)
            if cfg.control_port is not None:
                try:
                    ctl, _ = await loop.create_datagram_endpoint(
                        lambda: ControlProtocol(self), local_addr=("127.0.0.1", cfg.control_port))
                except OSError as exc:
                    raise FleetError(f"control port 127.0.0.1:{cfg.control_port}: {exc.strerror}") from exc
                transports.append(ctl)
                self.control_port = ctl.get_extra_info("sockname")[1]
            # The start-up objects (codec classes, vehicles, sockets) live as long as the fleet: moved
            # out of the collector's view, a full collection no longer walks them mid-run (a
            # multi-millisecond pause = late steps at 100 Hz). Undone in ``finally``.
            gc.collect()
            gc.freeze()
            frozen = True
            self.sched = DeadlineScheduler(self.dt, self.clock)
            self._t0 = self.sched.t0
            if on_ready is not None:
                on_ready(self)
            try:
                async with asyncio.TaskGroup() as tg:
                    for link, ep in zip(self.links, endpoints, strict=True):
                        tg.create_task(self._rx_loop(link, ep.queue), name=f"rx-{link.sysid}")
                    tg.create_task(self._stop_waiter(), name="stop")
                    # last: the receive tasks have reached their first await when it starts
                    tg.create_task(self._physics_loop(self.sched), name="physics")
            except* _Shutdown:
                pass
        finally:
            if frozen:
                gc.unfreeze()
            for ep in endpoints:
                ep.close()
            for tr in transports:
                tr.close()
            stats = self.collect_stats()
            log.info("fleet stopped: %s", stats.summary())
        return stats

    async def _stop_waiter(self) -> None:
        assert self._stop is not None
        duration = self.config.duration_s
        try:
            async with asyncio.timeout(duration):
                await self._stop.wait()
        except TimeoutError:
            pass
        raise _Shutdown

    async def _rx_loop(self, link: VehicleLink, q: asyncio.Queue[tuple[bytes, Addr]]) -> None:
        while True:
            data, addr = await q.get()
            link.handle_datagram(data, addr, self.now())
            for _ in range(256):  # drain without yielding per datagram, bounded
                try:
                    data, addr = q.get_nowait()
                except asyncio.QueueEmpty:
                    break
                link.handle_datagram(data, addr, self.now())

    async def _physics_loop(self, sched: DeadlineScheduler) -> None:
        sched.restart()
        self._t0 = sched.t0
        while True:
            delay = sched.delay()
            if delay > 0:
                await self._sleep(delay)
            else:
                await asyncio.sleep(0)  # let receive tasks run even when behind
            t = sched.sim_time_s
            self._apply_faults(t)
            for link in self.links:
                t_v = self.clock()
                link.tick(t)
                link.load = (self.clock() - t_v) / self.dt
            self.stats.steps += 1
            sched.step_done()

    def _apply_faults(self, t: float) -> None:
        if not len(self.faults):
            return
        for sysid, name, value, label in self.faults.due(t):
            try:
                lk = self.link(sysid)
                previous = lk.vehicle.params.get(name)
                stored = lk.set_param_local(name, value, t)
                self.faults.remember(label, sysid, previous)
                log.warning("t=%.2f vehicle %d: scheduled %s: %s = %g", t, sysid, label, name, stored)
            except (KeyError, ParamError) as exc:
                log.error("t=%.2f vehicle %d: scheduled %s of %s failed: %s", t, sysid, label, name, exc)
