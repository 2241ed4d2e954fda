"""The telemetry-stream registry of the simulated vehicles: every message they can send on a schedule.

Each stream is ONE :class:`Stream` entry: the message class, ONE field function computing the
constructor-order field tuple from a :class:`vehicle_sim.model.vehicle.Telemetry` sample (a list of tuples
for streams of several messages, None when there is nothing to send), the ``[telemetry]`` config
field (:class:`vehicle_sim.config.TelemetryRates`) with its default rate, and -- derived -- its
MAVLink id, its REQUEST_DATA_STREAM group (:data:`protocol.ardupilot.DATA_STREAM_GROUPS`) and its
fast path: a :class:`protocol.mavlink.FrameEncoder` for every single-message type without array
fields, which packs the same fields byte for byte as ``cls(*fields).pack`` without building a
message object (the telemetry hot path). The slow builder (:func:`messages`, e.g. for
MAV_CMD_REQUEST_MESSAGE) and the fast frame (:func:`frames`) use the same field function; a test
asserts they are byte-identical for every stream. Adding a stream = one entry here (plus its rate
field in ``TelemetryRates`` and, if it belongs to a group, its id in protocol.ardupilot).

:data:`STREAMS` is in frame order of a coalesced datagram. MAV_CMD_SET_MESSAGE_INTERVAL accepts
exactly these ids (ArduPilot answers DENIED for an id it has no ap_message for; so do we).
GPS_RAW_INT (2 Hz default: 3D fix, 10 satellites, SITL-like HDOP/VDOP) and EXTENDED_SYS_STATE
(1 Hz: IN_AIR, VTOL undefined) are what MAVSDK's gps_info() and in_air()/landed_state() are built
from; HOME_POSITION, GPS_GLOBAL_ORIGIN and AUTOPILOT_VERSION are off by default (sent on request
and, the first two, after each home change, as ArduPlane does) but may be streamed.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from protocol import ardupilot
from protocol import mavlink as mav
from protocol.link.encoder import Encoder
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.model.vehicle import Telemetry

if TYPE_CHECKING:
    from pydantic import BaseModel

__all__ = [
    "CAPABILITIES",
    "FLIGHT_SW_VERSION",
    "STREAMS",
    "STREAMS_BY_ID",
    "STREAM_GROUPS",
    "STREAM_IDS",
    "Stream",
    "StreamSource",
    "autopilot_version",
    "default_rates_hz",
    "frames",
    "messages",
    "vehicle_uid",
]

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


class _Counters(Protocol):
    rx_datagrams: int
    rx_invalid_datagrams: int

    @property
    def rx_rejected(self) -> int: ...


class StreamSource(Protocol):
    """What the field functions read besides the telemetry sample (a :class:`VehicleLink` is one)."""

    @property
    def home(self) -> mav.Home: ...

    @property
    def stats(self) -> _Counters: ...

    @property
    def load(self) -> float:
        """Fraction of a physics period spent on this vehicle (SYS_STATUS.load)."""
        ...

    @property
    def uid(self) -> int: ...

    @property
    def uid2(self) -> list[int]: ...

    def wall_clock(self) -> float:
        """Unix time (s)."""
        ...


Fields = tuple[Any, ...]
FieldsFn = Callable[[StreamSource, Telemetry], "Fields | list[Fields] | None"]


# ----------------------------------------------------------------------------- field functions


def _boot_ms(tel: Telemetry) -> int:
    return int(tel.t_s * 1000) & 0xFFFFFFFF


def _heartbeat(src: StreamSource, tel: Telemetry) -> Fields:
    status = ml.MAV_STATE_CRITICAL if tel.failsafe else ml.MAV_STATE_ACTIVE
    return (ml.MAV_TYPE_FIXED_WING, ml.MAV_AUTOPILOT_ARDUPILOTMEGA,
            ardupilot.base_mode_for(tel.mode, tel.armed), int(tel.mode), status, 3)


def _local_position_ned(src: StreamSource, tel: Telemetry) -> Fields:
    n, e, d = tel.pos_ned_m
    vn, ve, vd = tel.vel_ned_mps
    return (_boot_ms(tel), float(n), float(e), float(d), float(vn), float(ve), float(vd))


def _global_position_int(src: StreamSource, tel: Telemetry) -> Fields:
    n, e, d = tel.pos_ned_m
    vn, ve, vd = tel.vel_ned_mps
    lat, lon, alt = mav.ned_to_global(src.home, float(n), float(e), float(d))
    hdg = _clamp_int(float(tel.heading_deg) * 100.0, -(2**31), 2**31) % 36000
    return (_boot_ms(tel), round(lat * 1e7), round(lon * 1e7), _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
            _clamp_int(-d * 1000.0, -(2**31), 2**31 - 1), _clamp_int(vn * 100, -32768, 32767),
            _clamp_int(ve * 100, -32768, 32767), _clamp_int(vd * 100, -32768, 32767), hdg)


def _attitude(src: StreamSource, tel: Telemetry) -> Fields:
    return (_boot_ms(tel), float(tel.roll_rad), float(tel.pitch_rad), mav.wrap_pi(float(tel.yaw_rad)),
            0.0, 0.0, float(tel.yawspeed_radps))


def _vfr_hud(src: StreamSource, tel: Telemetry) -> Fields:
    d = float(tel.pos_ned_m[2])
    vd = float(tel.vel_ned_mps[2])
    return (float(tel.airspeed_mps), float(tel.groundspeed_mps),
            _clamp_int(float(tel.heading_deg), -(2**15), 2**15) % 360,
            _clamp_int(float(tel.throttle_pct), 0, 100), src.home.alt_m - d, -vd)


def _sys_status(src: StreamSource, tel: Telemetry) -> Fields:
    st = src.stats
    total = max(1, st.rx_datagrams)
    drop = _clamp_int(10000.0 * st.rx_invalid_datagrams / total, 0, 10000)
    # GEOFENCE healthy (no fence, never breached: MAVProxy says "fence breach" otherwise)
    return (_SENSORS, _SENSORS, _SENSORS | ml.MAV_SYS_STATUS_GEOFENCE,
            _clamp_int(src.load * 1000.0, 0, 1000), BATTERY_MV, BATTERY_CURRENT_CA, BATTERY_REMAINING_PCT,
            drop, min(st.rx_rejected, 65535), 0, 0, 0, 0, 0, 0, 0)


def _system_time(src: StreamSource, tel: Telemetry) -> Fields:
    return (int(src.wall_clock() * 1e6), _boot_ms(tel))


def _position_target_local_ned(src: StreamSource, tel: Telemetry) -> Fields | None:
    """The active GUIDED setpoint as flown (None: no setpoint, nothing to send)."""
    sp = tel.setpoint
    if sp is None:
        return None
    T = mav.PositionTargetTypemask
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
    return (_boot_ms(tel), ml.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, yaw, 0.0)


def _named_value_float(src: StreamSource, tel: Telemetry) -> list[Fields]:
    """THRUST/BETA after faults and saturation, THR_CMD/BETA_CMD before (N, rad)."""
    ms = _boot_ms(tel)
    return [(ms, name, float(v)) for name, v in (
        (b"THRUST", tel.thrust_n), (b"THR_CMD", tel.thrust_cmd_n),
        (b"BETA", tel.beta_rad), (b"BETA_CMD", tel.beta_cmd_rad),
    )]


def _gps_raw_int(src: StreamSource, tel: Telemetry) -> Fields:
    """The position of GLOBAL_POSITION_INT (same home conversion), groundspeed (cm/s) and course over
    ground from the NED velocity (cdeg, UINT16_MAX when not moving), the receiver constants above."""
    n, e, d = tel.pos_ned_m
    vn, ve = float(tel.vel_ned_mps[0]), float(tel.vel_ned_mps[1])
    lat, lon, alt = mav.ned_to_global(src.home, float(n), float(e), float(d))
    alt_mm = _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1)
    moving = vn * vn + ve * ve > 0.01  # > 0.1 m/s
    cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000 if moving else 65535
    return (int(tel.t_s * 1e6), GPS_FIX_TYPE, round(lat * 1e7), round(lon * 1e7), alt_mm, GPS_EPH,
            GPS_EPV, _clamp_int(float(tel.groundspeed_mps) * 100.0, 0, 65534), cog, GPS_SATELLITES,
            alt_mm, GPS_H_ACC_MM, GPS_V_ACC_MM, GPS_VEL_ACC_MMPS, 0, 0)


def _extended_sys_state(src: StreamSource, tel: Telemetry) -> Fields:
    return (VTOL_STATE, LANDED_STATE)


def _home_position(src: StreamSource, tel: Telemetry) -> Fields:
    """As ArduPilot's ``send_home_position``: home's latitude/longitude (degE7) and altitude AMSL (mm),
    x/y/z = home in the local NED frame from the origin (m), q = identity (ArduPlane 4.5; newer
    ArduPilot sends NaN = unknown), approach vector 0 (none), time_usec = time since boot (us)."""
    n, e, d = tel.home_ned_m
    lat, lon, alt = mav.ned_to_global(src.home, float(n), float(e), float(d))
    return (mav.deg_to_e7(lat), mav.deg_to_e7(lon), round(alt * 1000), float(n), float(e), float(d),
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(tel.t_s * 1e6))


def _gps_global_origin(src: StreamSource, tel: Telemetry) -> Fields:
    """The local NED frame's origin (the fleet's home location): degE7, mm AMSL, time since boot (us)."""
    h = src.home
    return (mav.deg_to_e7(h.lat_deg), mav.deg_to_e7(h.lon_deg), round(h.alt_m * 1000), int(tel.t_s * 1e6))


def _autopilot_version(src: StreamSource, tel: Telemetry | None) -> Fields:
    return (CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, list(b"frftcsim"), [0] * 8, [0] * 8, 0, 0,
            src.uid, src.uid2)


# ------------------------------------------------------------------------------------ registry


def _group_of(msgid: int) -> int | None:
    for group, ids in ardupilot.DATA_STREAM_GROUPS.items():
        if group != ardupilot.MAV_DATA_STREAM_ALL and msgid in ids:
            return group
    return None


@dataclass(frozen=True)
class Stream:
    """One telemetry stream (see the module doc). ``rate_field``: the TelemetryRates field holding
    its default rate (None: off by default, sent on request); ``multi``: the field function returns
    a list of field tuples (one message each)."""

    msg_cls: type[ml.MAVLink_message]
    fields: FieldsFn
    rate_field: str | None
    multi: bool = False
    msgid: int = field(init=False)
    name: str = field(init=False)
    #: The fast path, or None (array fields, or several messages).
    fast: mav.FrameEncoder | None = field(init=False)
    #: Its REQUEST_DATA_STREAM group (None: in none).
    group: int | None = field(init=False)

    def __post_init__(self) -> None:
        cls = self.msg_cls
        object.__setattr__(self, "msgid", int(cls.id))
        object.__setattr__(self, "name", str(cls.msgname))
        has_arrays = any(getattr(cls, "array_lengths", ()))
        object.__setattr__(self, "fast", None if self.multi or has_arrays else mav.FrameEncoder(cls))
        object.__setattr__(self, "group", _group_of(self.msgid))


STREAMS: tuple[Stream, ...] = (
    Stream(ml.MAVLink_heartbeat_message, _heartbeat, "heartbeat_hz"),
    Stream(ml.MAVLink_local_position_ned_message, _local_position_ned, "local_position_hz"),
    Stream(ml.MAVLink_global_position_int_message, _global_position_int, "global_position_hz"),
    Stream(ml.MAVLink_attitude_message, _attitude, "attitude_hz"),
    Stream(ml.MAVLink_vfr_hud_message, _vfr_hud, "vfr_hud_hz"),
    Stream(ml.MAVLink_sys_status_message, _sys_status, "sys_status_hz"),
    Stream(ml.MAVLink_system_time_message, _system_time, "system_time_hz"),
    Stream(ml.MAVLink_position_target_local_ned_message, _position_target_local_ned, "position_target_hz"),
    Stream(ml.MAVLink_named_value_float_message, _named_value_float, "named_value_hz", multi=True),
    Stream(ml.MAVLink_gps_raw_int_message, _gps_raw_int, "gps_raw_hz"),
    Stream(ml.MAVLink_extended_sys_state_message, _extended_sys_state, "extended_sys_state_hz"),
    Stream(ml.MAVLink_home_position_message, _home_position, None),
    Stream(ml.MAVLink_gps_global_origin_message, _gps_global_origin, None),
    Stream(ml.MAVLink_autopilot_version_message, _autopilot_version, None),
)
STREAMS_BY_ID: dict[int, Stream] = {s.msgid: s for s in STREAMS}
#: Every producible message id, in frame order.
STREAM_IDS: tuple[int, ...] = tuple(STREAMS_BY_ID)
#: REQUEST_DATA_STREAM groups (message ids) as this vehicle serves them: protocol.ardupilot's table
#: restricted to the streams above.
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    g: tuple(m for m in ids if m in STREAMS_BY_ID) for g, ids in ardupilot.DATA_STREAM_GROUPS.items()
}


def default_rates_hz(rates: BaseModel) -> dict[int, float]:
    """Default rate (Hz, 0 = off) per stream from the ``[telemetry]`` table (the fleet config's
    ``TelemetryRates``, read by field name: the endpoint does not import the shell's config)."""
    return {s.msgid: float(getattr(rates, s.rate_field)) if s.rate_field else 0.0 for s in STREAMS}


def messages(stream: Stream, src: StreamSource, tel: Telemetry) -> list[ml.MAVLink_message]:
    """The slow builder: the stream's message objects (``cls(*fields)``); [] when nothing to send."""
    f = stream.fields(src, tel)
    if f is None:
        return []
    cls = stream.msg_cls
    if stream.multi:
        assert isinstance(f, list)
        return [cls(*one) for one in f]
    assert isinstance(f, tuple)
    return [cls(*f)]


def frames(stream: Stream, src: StreamSource, tel: Telemetry, encoder: Encoder) -> list[bytes]:
    """The stream's encoded frames (fast path when it has one); [] when nothing to send."""
    fast = stream.fast
    if fast is not None:
        f = stream.fields(src, tel)
        return [] if f is None else [encoder.frame(fast, *f)]
    return [encoder.encode(m) for m in messages(stream, src, tel)]


def autopilot_version(src: StreamSource) -> ml.MAVLink_message:
    """AUTOPILOT_VERSION (capabilities, ArduPlane 4.5.0, the vehicle's uid); needs no telemetry."""
    return ml.MAVLink_autopilot_version_message(*_autopilot_version(src, None))
