"""ArduPilot/MAVLink vocabulary shared by the vehicles and the ground station, without the codec.

Pure (stdlib only, no pymavlink): the pure cores (vehicle autopilot, faults, params, vehicle; the
GCS control core) import this module; :mod:`protocol.mavlink` re-exports it next to the codec.

* Ids and ArduPlane custom mode numbers (:class:`PlaneMode`), HEARTBEAT.base_mode as ArduPlane
  computes it (:func:`base_mode_for`), REQUEST_DATA_STREAM groups (:data:`DATA_STREAM_GROUPS`); the
  numeric MAVLink ids are defined here (a test checks each against pymavlink's dialect).
* ``SET_POSITION_TARGET_LOCAL_NED`` type masks.
* Frames: the paper's horizontal state ``(x, z, psi_V)`` <-> NED, and local NED <-> global (lat, lon).
* Parameter names (ArduPlane names where ArduPlane has the parameter, ``SIM_*`` for fault injection).

Frame convention (paper <-> NED), chosen once for the whole project
-------------------------------------------------------------------
The paper's eq. (2) has ``x' = V cos(psi_V)`` and ``z' = -V sin(psi_V)``. We take

    x = north [m],   z = east [m],   psi_V = -yaw [rad]

where ``yaw`` is the NED heading of the velocity (0 = north, +pi/2 = east, clockwise positive, as in
MAVLink ATTITUDE.yaw / VFR_HUD.heading). Check: ``x' = V cos(-yaw) = V cos(yaw) = v_north`` and
``z' = -V sin(-yaw) = V sin(yaw) = v_east``. The paper's positions are therefore exactly the NED north
and east coordinates (a formation offset ``h = (dx, dz)`` is ``dx`` m north and ``dz`` m east), and only
the heading angle changes sign: ``psi_V`` is counter-clockwise positive seen from above (a positive
``psi_V'`` is a left turn). Altitude is not part of the paper's state; NED ``down = -alt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

__all__ = [
    "AIRSPEED_CRUISE",
    "AIRSPEED_MAX",
    "AIRSPEED_MIN",
    "DATA_STREAM_GROUPS",
    "DEFAULT_HOME",
    "EARTH_RADIUS_M",
    "FS_GCS_ENABL",
    "FS_LONG_ACTN",
    "FS_LONG_TIMEOUT",
    "GCS_SYSID_DEFAULT",
    "GUIDED_LIKE_MODES",
    "GUID_TIMEOUT",
    "MANUAL_LIKE_MODES",
    "MAV_DATA_STREAM_ALL",
    "MAV_DATA_STREAM_EXTENDED_STATUS",
    "MAV_DATA_STREAM_EXTRA1",
    "MAV_DATA_STREAM_EXTRA2",
    "MAV_DATA_STREAM_EXTRA3",
    "MAV_DATA_STREAM_POSITION",
    "MAV_DATA_STREAM_RAW_CONTROLLER",
    "MAV_DATA_STREAM_RAW_SENSORS",
    "MAV_DATA_STREAM_RC_CHANNELS",
    "MAV_GCS_SYSID",
    "MAV_MODE_FLAG_AUTO_ENABLED",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_GUIDED_ENABLED",
    "MAV_MODE_FLAG_HIL_ENABLED",
    "MAV_MODE_FLAG_MANUAL_INPUT_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED",
    "MAV_MODE_FLAG_STABILIZE_ENABLED",
    "MAV_MODE_FLAG_TEST_ENABLED",
    "MSG_ID_ATTITUDE",
    "MSG_ID_AUTOPILOT_VERSION",
    "MSG_ID_EXTENDED_SYS_STATE",
    "MSG_ID_GLOBAL_POSITION_INT",
    "MSG_ID_GPS_RAW_INT",
    "MSG_ID_HEARTBEAT",
    "MSG_ID_HOME_POSITION",
    "MSG_ID_LOCAL_POSITION_NED",
    "MSG_ID_NAMED_VALUE_FLOAT",
    "MSG_ID_POSITION_TARGET_LOCAL_NED",
    "MSG_ID_SET_MODE",
    "MSG_ID_SET_POSITION_TARGET_LOCAL_NED",
    "MSG_ID_SYSTEM_TIME",
    "MSG_ID_SYS_STATUS",
    "MSG_ID_VFR_HUD",
    "SIGNING_REQUIRE",
    "SIM_FLT_MU_B",
    "SIM_FLT_MU_P",
    "SIM_FLT_PERIOD",
    "SIM_FLT_START",
    "SIM_FLT_T0",
    "SIM_FLT_TYPE",
    "SIM_LINK_CUT",
    "SIM_LINK_CUT_S",
    "SIM_SAT_B_MAX",
    "SIM_SAT_ENABLE",
    "SIM_SAT_P_MAX",
    "SUPPORTED_MODES",
    "SYSID_THISMAV",
    "TYPE_MASK_POS",
    "TYPE_MASK_POS_VEL",
    "TYPE_MASK_POS_VEL_ACC",
    "TYPE_MASK_VEL",
    "VEHICLE_COMPID",
    "WP_LOITER_RAD",
    "Home",
    "PlaneMode",
    "PositionTargetTypemask",
    "base_mode_for",
    "deg_to_e7",
    "e7_to_deg",
    "global_to_ned",
    "mode_from_name",
    "mode_name",
    "ned_to_global",
    "ned_to_paper",
    "ned_vel_to_paper",
    "paper_to_ned",
    "paper_vel_to_ned",
    "psi_v_from_yaw",
    "uses_acceleration",
    "uses_position",
    "uses_velocity",
    "wrap_pi",
    "yaw_from_psi_v",
]

# --------------------------------------------------------------------------------------------- ids

#: Default system id of the ground station (MAVProxy/Mission Planner/QGC convention).
GCS_SYSID_DEFAULT = 255
#: Component id of every simulated vehicle (MAV_COMP_ID_AUTOPILOT1).
VEHICLE_COMPID = 1

# -------------------------------------------------------------------------------- message ids
# The MAVLink message ids this project's vehicles produce or answer with (common.xml numbers).

MSG_ID_HEARTBEAT = 0
MSG_ID_SYS_STATUS = 1
MSG_ID_SYSTEM_TIME = 2
MSG_ID_SET_MODE = 11
MSG_ID_GPS_RAW_INT = 24
MSG_ID_ATTITUDE = 30
MSG_ID_LOCAL_POSITION_NED = 32
MSG_ID_GLOBAL_POSITION_INT = 33
MSG_ID_VFR_HUD = 74
MSG_ID_SET_POSITION_TARGET_LOCAL_NED = 84
MSG_ID_POSITION_TARGET_LOCAL_NED = 85
MSG_ID_AUTOPILOT_VERSION = 148
MSG_ID_HOME_POSITION = 242
MSG_ID_EXTENDED_SYS_STATE = 245
MSG_ID_NAMED_VALUE_FLOAT = 251

# ------------------------------------------------------------------------------------------- modes


class PlaneMode(IntEnum):
    """ArduPlane custom mode numbers (HEARTBEAT.custom_mode, MAV_CMD_DO_SET_MODE param2)."""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    TRAINING = 3
    ACRO = 4
    FBWA = 5
    FBWB = 6
    CRUISE = 7
    AUTOTUNE = 8
    AUTO = 10
    RTL = 11
    LOITER = 12
    TAKEOFF = 13
    AVOID_ADSB = 14
    GUIDED = 15
    INITIALISING = 16
    QSTABILIZE = 17
    QHOVER = 18
    QLOITER = 19
    QLAND = 20
    QRTL = 21
    QAUTOTUNE = 22
    QACRO = 23
    THERMAL = 24
    LOITERALTQLAND = 25  # pymavlink/MAVProxy spelling
    AUTOLAND = 26


#: Modes the simulated vehicles implement; the others are rejected (COMMAND_ACK DENIED/UNSUPPORTED).
SUPPORTED_MODES: frozenset[PlaneMode] = frozenset(
    {PlaneMode.MANUAL, PlaneMode.RTL, PlaneMode.LOITER, PlaneMode.GUIDED}
)

#: Modes in which ArduPlane sets MAV_MODE_FLAG_GUIDED_ENABLED in HEARTBEAT.base_mode (the autopilot
#: navigates on its own: missions, RTL, loiters, guided targets).
GUIDED_LIKE_MODES: frozenset[PlaneMode] = frozenset(
    {PlaneMode.AUTO, PlaneMode.RTL, PlaneMode.LOITER, PlaneMode.GUIDED, PlaneMode.CIRCLE, PlaneMode.TAKEOFF,
     PlaneMode.AVOID_ADSB}
)
#: Modes in which ArduPlane sets MAV_MODE_FLAG_MANUAL_INPUT_ENABLED (STABILIZE_ENABLED otherwise).
MANUAL_LIKE_MODES: frozenset[PlaneMode] = frozenset({PlaneMode.MANUAL, PlaneMode.TRAINING, PlaneMode.ACRO})

# MAV_MODE_FLAG bits of HEARTBEAT.base_mode.
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_TEST_ENABLED = 2
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128


def base_mode_for(mode: int, armed: bool) -> int:
    """HEARTBEAT.base_mode the way ArduPlane computes it: custom mode enabled, manual input or
    stabilize, guided for the navigating modes, safety armed when armed."""
    bm = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    try:
        m: PlaneMode | None = PlaneMode(int(mode))
    except ValueError:
        m = None
    if m in MANUAL_LIKE_MODES:
        bm |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    else:
        bm |= MAV_MODE_FLAG_STABILIZE_ENABLED
    if m in GUIDED_LIKE_MODES:
        bm |= MAV_MODE_FLAG_GUIDED_ENABLED
    if armed:
        bm |= MAV_MODE_FLAG_SAFETY_ARMED
    return bm


_MODE_ALIASES = {"FLY_BY_WIRE_A": PlaneMode.FBWA, "FLY_BY_WIRE_B": PlaneMode.FBWB,
                 "INITIALIZING": PlaneMode.INITIALISING, "LOITER_ALT_QLAND": PlaneMode.LOITERALTQLAND}


def mode_name(n: int) -> str:
    """ArduPlane mode name for a custom mode number (``"MODE(n)"`` for unknown numbers)."""
    try:
        return PlaneMode(int(n)).name
    except ValueError:
        return f"MODE({int(n)})"


def mode_from_name(s: str) -> PlaneMode:
    """Mode from its name (case-insensitive, MAVProxy/pymavlink spellings accepted); ValueError if unknown."""
    key = s.strip().upper().replace(" ", "_")
    if key in PlaneMode.__members__:
        return PlaneMode[key]
    if key in _MODE_ALIASES:
        return _MODE_ALIASES[key]
    raise ValueError(f"unknown ArduPlane mode {s!r}; known: {', '.join(PlaneMode.__members__)}")


# ----------------------------------------------------------------------- REQUEST_DATA_STREAM groups

MAV_DATA_STREAM_ALL = 0
MAV_DATA_STREAM_RAW_SENSORS = 1
MAV_DATA_STREAM_EXTENDED_STATUS = 2
MAV_DATA_STREAM_RC_CHANNELS = 3
MAV_DATA_STREAM_RAW_CONTROLLER = 4
MAV_DATA_STREAM_POSITION = 6
MAV_DATA_STREAM_EXTRA1 = 10
MAV_DATA_STREAM_EXTRA2 = 11
MAV_DATA_STREAM_EXTRA3 = 12

#: REQUEST_DATA_STREAM groups (message ids) as ArduPlane maps them, restricted to the messages the
#: simulated vehicles produce: GPS_RAW_INT is in ArduPilot's EXTENDED_STATUS group (SRx_EXT_STAT),
#: EXTENDED_SYS_STATE and POSITION_TARGET_LOCAL_NED with it; ALL is every message of the others.
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    MAV_DATA_STREAM_RAW_SENSORS: (),
    MAV_DATA_STREAM_EXTENDED_STATUS: (MSG_ID_SYS_STATUS, MSG_ID_GPS_RAW_INT, MSG_ID_POSITION_TARGET_LOCAL_NED,
                                      MSG_ID_EXTENDED_SYS_STATE),
    MAV_DATA_STREAM_RC_CHANNELS: (),
    MAV_DATA_STREAM_RAW_CONTROLLER: (),
    MAV_DATA_STREAM_POSITION: (MSG_ID_GLOBAL_POSITION_INT, MSG_ID_LOCAL_POSITION_NED),
    MAV_DATA_STREAM_EXTRA1: (MSG_ID_ATTITUDE,),
    MAV_DATA_STREAM_EXTRA2: (MSG_ID_VFR_HUD,),
    MAV_DATA_STREAM_EXTRA3: (MSG_ID_SYSTEM_TIME,),
}
DATA_STREAM_GROUPS[MAV_DATA_STREAM_ALL] = tuple(sorted({m for g in DATA_STREAM_GROUPS.values() for m in g}))

# -------------------------------------------------------------------------------------- type masks


class PositionTargetTypemask(IntEnum):
    """POSITION_TARGET_TYPEMASK bits: a set bit means 'ignore this field'."""

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048


_T = PositionTargetTypemask
_POS_BITS = _T.X_IGNORE | _T.Y_IGNORE | _T.Z_IGNORE
_VEL_BITS = _T.VX_IGNORE | _T.VY_IGNORE | _T.VZ_IGNORE
_ACC_BITS = _T.AX_IGNORE | _T.AY_IGNORE | _T.AZ_IGNORE

#: Position + velocity, acceleration and yaw rate ignored: 0x09C0 (DESIGN "Wire conventions").
#: Note that 0x09C0 leaves YAW_IGNORE clear (the yaw field is formally "used"); a fixed wing's
#: heading follows its velocity, so the simulated vehicles ignore the yaw field whatever the mask.
TYPE_MASK_POS_VEL = int(_ACC_BITS | _T.YAW_RATE_IGNORE)
#: Position + velocity + acceleration feedforward, yaw rate ignored (same yaw bit as 0x09C0): 0x0800.
TYPE_MASK_POS_VEL_ACC = int(_T.YAW_RATE_IGNORE)
#: Position only (velocity, acceleration, yaw, yaw rate ignored): 0x0DF8.
TYPE_MASK_POS = int(_VEL_BITS | _ACC_BITS | _T.YAW_IGNORE | _T.YAW_RATE_IGNORE)
#: Velocity only (position, acceleration, yaw, yaw rate ignored): 0x0DC7.
TYPE_MASK_VEL = int(_POS_BITS | _ACC_BITS | _T.YAW_IGNORE | _T.YAW_RATE_IGNORE)

assert TYPE_MASK_POS_VEL == 0x09C0


def uses_position(mask: int) -> bool:
    """True when the horizontal position (x and y) of the setpoint is to be used."""
    return not (int(mask) & (_T.X_IGNORE | _T.Y_IGNORE))


def uses_velocity(mask: int) -> bool:
    """True when the horizontal velocity (vx and vy) of the setpoint is to be used."""
    return not (int(mask) & (_T.VX_IGNORE | _T.VY_IGNORE))


def uses_acceleration(mask: int) -> bool:
    """True when the horizontal acceleration (afx, afy) is to be used (and FORCE_SET is clear)."""
    m = int(mask)
    return not (m & (_T.AX_IGNORE | _T.AY_IGNORE)) and not (m & _T.FORCE_SET)


# ---------------------------------------------------------------------------- paper <-> NED frames


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def psi_v_from_yaw(yaw_ned_rad: float) -> float:
    """The paper's psi_V (counter-clockwise) from a NED heading (clockwise from north): ``-yaw``."""
    return -yaw_ned_rad


def yaw_from_psi_v(psi_v_rad: float) -> float:
    """NED heading (clockwise from north, wrapped to [-pi, pi)) from the paper's psi_V."""
    return wrap_pi(-psi_v_rad)


def paper_to_ned(x_m: float, z_m: float, psi_v_rad: float) -> tuple[float, float, float]:
    """Paper ``(x, z, psi_V)`` -> ``(north_m, east_m, yaw_ned_rad)``: x = north, z = east, yaw = -psi_V."""
    return float(x_m), float(z_m), yaw_from_psi_v(psi_v_rad)


def ned_to_paper(north_m: float, east_m: float, yaw_ned_rad: float) -> tuple[float, float, float]:
    """``(north_m, east_m, yaw_ned_rad)`` -> paper ``(x, z, psi_V)`` with psi_V wrapped to [-pi, pi)."""
    return float(north_m), float(east_m), wrap_pi(-yaw_ned_rad)


def paper_vel_to_ned(speed_mps: float, psi_v_rad: float) -> tuple[float, float]:
    """Velocity ``(v_north, v_east)`` of eq. (2): ``(V cos psi_V, -V sin psi_V)``."""
    return speed_mps * math.cos(psi_v_rad), -speed_mps * math.sin(psi_v_rad)


def ned_vel_to_paper(v_north_mps: float, v_east_mps: float) -> tuple[float, float]:
    """``(V, psi_V)`` from a horizontal NED velocity (psi_V = -atan2(v_east, v_north))."""
    return math.hypot(v_north_mps, v_east_mps), -math.atan2(v_east_mps, v_north_mps)


# -------------------------------------------------------------------------------- NED <-> global

#: WGS84 equatorial radius (m), the radius ArduPilot's flat-earth LOCATION_SCALING_FACTOR uses.
EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True)
class Home:
    """Origin of the local NED frame: WGS84 latitude/longitude (deg) and altitude AMSL (m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (-90.0 < self.lat_deg < 90.0):
            raise ValueError(f"home latitude must be in (-90, 90) deg, got {self.lat_deg}")
        if not (-180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"home longitude must be in [-180, 180] deg, got {self.lon_deg}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"home altitude must be finite, got {self.alt_m}")


#: ArduPilot SITL's default location (CMAC, Canberra Model Aircraft Club): an arbitrary field location.
DEFAULT_HOME = Home(-35.363261, 149.165230, 584.0)


def ned_to_global(
    home: Home, north_m: float, east_m: float, down_m: float = 0.0
) -> tuple[float, float, float]:
    """Local NED offset from ``home`` -> (lat_deg, lon_deg, alt_m AMSL). Flat earth, sphere of WGS84 radius.

    The east scale uses the cosine of the mean of the home and point latitudes (like ArduPilot's
    ``Location::get_distance_NE``), which keeps the error against the spherical great-circle
    distance below 0.1 m within 10 km; :func:`global_to_ned` is its exact inverse.
    """
    lat0 = math.radians(home.lat_deg)
    lat = lat0 + north_m / EARTH_RADIUS_M
    lat_mid = 0.5 * (lat0 + lat)
    lon = math.radians(home.lon_deg) + east_m / (EARTH_RADIUS_M * math.cos(lat_mid))
    lon_deg = (math.degrees(lon) + 180.0) % 360.0 - 180.0
    return math.degrees(lat), lon_deg, home.alt_m - down_m


def global_to_ned(
    home: Home, lat_deg: float, lon_deg: float, alt_m: float | None = None
) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m AMSL) -> local NED (north_m, east_m, down_m) from ``home``.

    ``alt_m=None`` gives ``down_m = 0`` (same altitude as home).
    """
    lat0 = math.radians(home.lat_deg)
    lat = math.radians(lat_deg)
    dlon_deg = (lon_deg - home.lon_deg + 180.0) % 360.0 - 180.0
    north = (lat - lat0) * EARTH_RADIUS_M
    east = math.radians(dlon_deg) * EARTH_RADIUS_M * math.cos(0.5 * (lat0 + lat))
    down = 0.0 if alt_m is None else home.alt_m - alt_m
    return north, east, down


def deg_to_e7(deg: float) -> int:
    """Degrees -> MAVLink int32 degE7 (rounded)."""
    return round(deg * 1e7)


def e7_to_deg(e7: int) -> float:
    """MAVLink int32 degE7 -> degrees."""
    return int(e7) * 1e-7


# ----------------------------------------------------------------------------------- param names
# ArduPlane parameter names where ArduPlane has the parameter (all <= 16 chars, the PARAM_* limit).

#: Guided-mode setpoint timeout (s); ArduPilot ParametersG2 ``GUID_TIMEOUT`` (default 3 s).
GUID_TIMEOUT = "GUID_TIMEOUT"
#: GCS failsafe enable (0 off, 1 on); ArduPlane ``FS_GCS_ENABL``.
FS_GCS_ENABL = "FS_GCS_ENABL"
#: Long failsafe timeout (s); ArduPlane ``FS_LONG_TIMEOUT``.
FS_LONG_TIMEOUT = "FS_LONG_TIMEOUT"
#: Long failsafe action (0 continue, 1 RTL, 2 glide); ArduPlane ``FS_LONG_ACTN``.
FS_LONG_ACTN = "FS_LONG_ACTN"
#: System id of the GCS whose heartbeats count (ArduPilot 4.7 ``MAV_GCS_SYSID``, formerly SYSID_MYGCS).
MAV_GCS_SYSID = "MAV_GCS_SYSID"
#: The vehicle's own system id; ArduPilot ``SYSID_THISMAV`` (read-only in the simulator).
SYSID_THISMAV = "SYSID_THISMAV"
#: Loiter radius (m; negative = counter-clockwise); ArduPlane ``WP_LOITER_RAD``.
WP_LOITER_RAD = "WP_LOITER_RAD"
#: Cruise airspeed (m/s); ArduPlane 4.5+ ``AIRSPEED_CRUISE`` (formerly TRIM_ARSPD_CM).
AIRSPEED_CRUISE = "AIRSPEED_CRUISE"
#: Minimum airspeed the autopilot commands (m/s); ArduPlane 4.5+ ``AIRSPEED_MIN``.
AIRSPEED_MIN = "AIRSPEED_MIN"
#: Maximum airspeed the autopilot commands (m/s); ArduPlane 4.5+ ``AIRSPEED_MAX``.
AIRSPEED_MAX = "AIRSPEED_MAX"
#: Reject unsigned commands/setpoints when a signing key is configured (1) or accept them (0).
#: Not an ArduPilot parameter: ArduPilot rejects unsigned frames once a key is set, unless
#: ``MAV_OPTIONS`` bit 0 allows them; this is the simulator's switch for the same policy.
SIGNING_REQUIRE = "SIGNING_REQUIRE"

# Simulator fault injection (the SIM_ prefix is ArduPilot SITL's namespace for simulation parameters).
#: Fault profile: protocol.faults.FaultKind (0 none, 1 constant, 2 sin^2/cos^2, 3 failure).
SIM_FLT_TYPE = "SIM_FLT_TYPE"
#: Fault rate mu_P (constant) or amplitude a_P (sin^2 profile), 0..1.
SIM_FLT_MU_P = "SIM_FLT_MU_P"
#: Fault rate mu_beta (constant) or amplitude a_beta (cos^2 profile), 0..1.
SIM_FLT_MU_B = "SIM_FLT_MU_B"
#: The T (s) of ``sin^2(pi t / T)`` (20 s in the paper).
SIM_FLT_PERIOD = "SIM_FLT_PERIOD"
#: Fault start time (s, vehicle time); 0 = from the moment the fault parameters are set.
SIM_FLT_START = "SIM_FLT_START"
#: Vehicle time of the sin^2/cos^2 profile's t = 0 (s; 0 = the vehicle's boot).
SIM_FLT_T0 = "SIM_FLT_T0"
#: Actuator saturation on (1) / off (0).
SIM_SAT_ENABLE = "SIM_SAT_ENABLE"
#: Thrust saturation |P| <= SIM_SAT_P_MAX (N).
SIM_SAT_P_MAX = "SIM_SAT_P_MAX"
#: Sideslip saturation |beta| <= SIM_SAT_B_MAX (rad).
SIM_SAT_B_MAX = "SIM_SAT_B_MAX"
#: Communication fault: 1 = the vehicle's MAVLink link is cut (endpoint drops all traffic).
SIM_LINK_CUT = "SIM_LINK_CUT"
#: Timed communication fault: the link is cut for this many seconds from the next physics step, then
#: restored by the vehicle itself (set over the link before it goes down, as ArduPilot's SIM_* are).
SIM_LINK_CUT_S = "SIM_LINK_CUT_S"
