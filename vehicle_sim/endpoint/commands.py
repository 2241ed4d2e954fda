"""COMMAND_LONG / COMMAND_INT of a simulated vehicle: the command table (command id -> handler).

Every command gets a COMMAND_ACK (to the sender, ``target_system``/``component`` = its ids) and then
the handler's follow-up messages; a command not in :data:`COMMANDS` is answered
MAV_RESULT_UNSUPPORTED. The seven parameters arrive as floats; COMMAND_INT's x/y (param5/6) are its
int32 fields and ``frame`` its coordinate frame (None for COMMAND_LONG).

Input checks (one rule for every handler): a parameter a handler reads as an integer goes through
:func:`as_int` -- NaN, +-inf or a value outside the integer's range raises :class:`Denied` -- and a
latitude/longitude through :func:`lat_lon_deg` (outside +-90 / +-180 deg: :class:`Denied`);
:func:`run_command` answers a :class:`Denied` with MAV_RESULT_DENIED. A handler that raises anything
else is answered MAV_RESULT_FAILED and the error is counted (``handler_errors``) and logged by the link.

| command | result |
|---|---|
| COMPONENT_ARM_DISARM | param1 0/1; DENIED otherwise; FAILED if the vehicle refuses (disarm in flight) |
| DO_SET_MODE | param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 an implemented ArduPlane mode |
| NAV_RETURN_TO_LAUNCH, NAV_LOITER_UNLIM | RTL, LOITER |
| DO_REPOSITION | guided loiter at a position (:func:`_reposition`) |
| DO_CHANGE_SPEED | param2 m/s within AIRSPEED_MIN..MAX (< 0: no change, accepted) |
| DO_SET_HOME | param1 1: here; 0: param5/6 lat/lon, param7 alt; HOME_POSITION to every channel |
| GET_HOME_POSITION | ACCEPTED, then HOME_POSITION and GPS_GLOBAL_ORIGIN (as ArduPilot) |
| SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL | per channel; producible streams only (endpoint.streams) |
| REQUEST_MESSAGE | one message of a producible stream now (FAILED when it has nothing to send) |
| REQUEST_AUTOPILOT_CAPABILITIES | AUTOPILOT_VERSION |
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from protocol import mavlink as mav
from protocol.link.peers import Channel
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.endpoint import streams
from vehicle_sim.endpoint.context import LinkContext

__all__ = ["COMMANDS", "CommandParams", "Denied", "Outcome", "ack", "as_int", "home_messages", "lat_lon_deg",
           "on_command_int", "on_command_long", "run_command", "set_mode_result"]

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
UINT32_MAX = 2**32 - 1
#: MAVLink 2 message ids are 24-bit.
MSGID_MAX = 2**24 - 1
#: DO_SET_HOME farther than this from the local origin is refused (ArduPilot refuses a home far from
#: its EKF origin too; 50 km keeps the flat-earth conversion of protocol.ardupilot well inside 0.1 %).
HOME_MAX_DISTANCE_M = 50_000.0

#: param1..param7 (COMMAND_INT: param1..4, x, y, z).
CommandParams = tuple[float, float, float, float, float, float, float]


class Denied(ValueError):
    """A command parameter the vehicle cannot use: :func:`run_command` answers MAV_RESULT_DENIED."""


def as_int(value: float, lo: int = INT32_MIN, hi: int = INT32_MAX, nan: int | None = None) -> int:
    """A float command parameter as the integer a C autopilot would cast it to (truncated toward 0).

    :class:`Denied` for +-inf, for NaN (unless ``nan`` gives the value MAVLink's "unset" NaN stands
    for) and for a value outside ``[lo, hi]`` -- the one check every float-to-int conversion of the
    command table goes through (``int(nan)`` raises ValueError, ``int(inf)`` OverflowError)."""
    v = float(value)
    if v != v:  # NaN
        if nan is None:
            raise Denied("parameter is NaN")
        return nan
    if v in (math.inf, -math.inf):
        raise Denied(f"parameter is {v}")
    i = int(v)
    if not lo <= i <= hi:
        raise Denied(f"parameter {v:g} outside [{lo}, {hi}]")
    return i


def lat_lon_deg(lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(lat, lon) in degrees when both are finite and within +-90 / +-180 deg; :class:`Denied` otherwise
    (ArduPilot's ``check_latlng``)."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)
            and -90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
        raise Denied(f"latitude/longitude {lat_deg:g}/{lon_deg:g} deg out of range")
    return float(lat_deg), float(lon_deg)


@dataclass(frozen=True)
class Outcome:
    """A command's MAV_RESULT and the messages sent after its COMMAND_ACK."""

    result: int
    replies: tuple[ml.MAVLink_message, ...] = ()


CommandHandler = Callable[["LinkContext", Channel, float, CommandParams, "int | None"], Outcome]


def ack(link: LinkContext, ch: Channel, command: int, result: int) -> None:
    link.reply(ml.MAVLink_command_ack_message(command, result, 0, 0, ch.src_sysid, ch.src_compid), ch)


def set_mode_result(link: LinkContext, mode: int, t: float) -> int:
    """Switch to ArduPlane mode number ``mode``: DENIED unless implemented, FAILED if refused."""
    try:
        m = mav.PlaneMode(int(mode))
    except ValueError:
        return ml.MAV_RESULT_DENIED
    if m not in mav.SUPPORTED_MODES:
        return ml.MAV_RESULT_DENIED
    return ml.MAV_RESULT_ACCEPTED if link.vehicle.set_mode(m, t) else ml.MAV_RESULT_FAILED


def home_messages(link: LinkContext) -> list[ml.MAVLink_message]:
    """HOME_POSITION and GPS_GLOBAL_ORIGIN, what ArduPilot sends when home is set or asked for."""
    tel = link.vehicle.telemetry()
    out: list[ml.MAVLink_message] = []
    for mid in (ml.MAVLINK_MSG_ID_HOME_POSITION, ml.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN):
        out += streams.messages(streams.STREAMS_BY_ID[mid], link, tel)
    return out


# ------------------------------------------------------------------------------------ handlers


def _arm_disarm(link: LinkContext, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    if p[0] not in (0.0, 1.0):
        return Outcome(ml.MAV_RESULT_DENIED)
    return Outcome(ml.MAV_RESULT_ACCEPTED if link.vehicle.arm(p[0] == 1.0, t) else ml.MAV_RESULT_FAILED)


def _do_set_mode(link: LinkContext, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    """param1 MAV_MODE flags (uint8), param2 the custom mode (uint32)."""
    base, custom = as_int(p[0], 0, 255), as_int(p[1], 0, UINT32_MAX)
    if base & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return Outcome(set_mode_result(link, custom, t))
    return Outcome(ml.MAV_RESULT_DENIED)


def _return_to_launch(link: LinkContext, ch: Channel, t: float, p: CommandParams,
                      frame: int | None) -> Outcome:
    return Outcome(set_mode_result(link, mav.PlaneMode.RTL, t))


def _loiter_unlim(link: LinkContext, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    return Outcome(set_mode_result(link, mav.PlaneMode.LOITER, t))


def _change_speed(link: LinkContext, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    speed = p[1]
    if not math.isfinite(speed):
        return Outcome(ml.MAV_RESULT_DENIED)
    if speed < 0:  # -1 / -2: no change
        return Outcome(ml.MAV_RESULT_ACCEPTED)
    if speed == 0:
        return Outcome(ml.MAV_RESULT_DENIED)
    return Outcome(ml.MAV_RESULT_ACCEPTED if link.vehicle.change_speed(speed) else ml.MAV_RESULT_DENIED)


def _set_message_interval(link: LinkContext, ch: Channel, t: float, p: CommandParams,
                          frame: int | None) -> Outcome:
    """param1 message id, param2 interval in us: 0 = default, < 0 = off; restarts the stream now."""
    mid, us = as_int(p[0], 0, MSGID_MAX), as_int(p[1])
    if mid not in streams.STREAMS_BY_ID:
        return Outcome(ml.MAV_RESULT_DENIED)
    link.schedule.set_interval(ch, mid, None if us == 0 else math.inf if us < 0 else us * 1e-6, t)
    return Outcome(ml.MAV_RESULT_ACCEPTED)


def _get_message_interval(link: LinkContext, ch: Channel, t: float, p: CommandParams,
                          frame: int | None) -> Outcome:
    """MESSAGE_INTERVAL: the interval in us on this channel, -1 = off, 0 = not producible."""
    mid = as_int(p[0], 0, 0xFFFF)  # MESSAGE_INTERVAL.message_id is a uint16
    if mid in streams.STREAMS_BY_ID:
        iv = link.schedule.interval(ch, mid)
        us = -1 if math.isinf(iv) else round(iv * 1e6)
    else:
        us = 0
    return Outcome(ml.MAV_RESULT_ACCEPTED, (ml.MAVLink_message_interval_message(mid, us),))


def _request_message(link: LinkContext, ch: Channel, t: float, p: CommandParams,
                     frame: int | None) -> Outcome:
    stream = streams.STREAMS_BY_ID.get(as_int(p[0], 0, MSGID_MAX))
    if stream is None:
        return Outcome(ml.MAV_RESULT_UNSUPPORTED)
    msgs = streams.messages(stream, link, link.vehicle.telemetry())
    return Outcome(ml.MAV_RESULT_ACCEPTED, tuple(msgs)) if msgs else Outcome(ml.MAV_RESULT_FAILED)


def _request_autopilot_capabilities(link: LinkContext, ch: Channel, t: float, p: CommandParams,
                                    frame: int | None) -> Outcome:
    return Outcome(ml.MAV_RESULT_ACCEPTED, (streams.autopilot_version(link),))


def _get_home_position(link: LinkContext, ch: Channel, t: float, p: CommandParams,
                       frame: int | None) -> Outcome:
    """MAV_CMD_GET_HOME_POSITION (MAVProxy, QGC): home is always set here (at boot)."""
    return Outcome(ml.MAV_RESULT_ACCEPTED, tuple(home_messages(link)))


def _global_frame(frame: int | None) -> bool:
    """True: the altitude is relative to home; False: AMSL. COMMAND_LONG (None): relative.
    :class:`Denied` for a frame that is not global."""
    if frame is None or frame in (ml.MAV_FRAME_GLOBAL_RELATIVE_ALT, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return True
    if frame in (ml.MAV_FRAME_GLOBAL, ml.MAV_FRAME_GLOBAL_INT):
        return False
    raise Denied(f"frame {frame} is not a global frame")


def _location(p: CommandParams, frame: int | None) -> tuple[float, float] | None:
    """(lat, lon) deg from param5/6: COMMAND_LONG degrees (NaN or 0/0 = none given), COMMAND_INT
    degE7 (INT32_MAX or 0/0 = none given); None = none given; :class:`Denied` when out of range (a
    degE7 value in a COMMAND_LONG is out of range: denied, as ArduPilot, not guessed)."""
    x, y = p[4], p[5]
    if frame is None:
        if math.isnan(x) or math.isnan(y) or (x == 0 and y == 0):
            return None
        return lat_lon_deg(x, y)
    xi, yi = as_int(x), as_int(y)
    if xi == INT32_MAX or yi == INT32_MAX or (xi == 0 and yi == 0):
        return None
    return lat_lon_deg(mav.e7_to_deg(xi), mav.e7_to_deg(yi))


def _reposition(link: LinkContext, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    """Guided loiter at (param5, param6) -- COMMAND_LONG: degrees, altitude relative to home;
    COMMAND_INT: degE7 in a GLOBAL(_RELATIVE_ALT)(_INT) frame; none given = the current position
    (see :func:`_location`; out of range: DENIED, as ArduPilot's ``check_latlng``) -- with param1 > 0
    a new cruise speed and param2's MAV_DO_REPOSITION_FLAGS_CHANGE_MODE a switch to GUIDED first."""
    speed, flags = p[0], as_int(p[1], 0, UINT32_MAX, nan=0)
    vehicle, home = link.vehicle, link.home
    relative = _global_frame(frame)
    loc = _location(p, frame)
    if loc is not None:
        n, e, _ = mav.global_to_ned(home, loc[0], loc[1], None)
    else:
        tel = vehicle.telemetry()
        n, e = float(tel.pos_ned_m[0]), float(tel.pos_ned_m[1])
    z = p[6]
    alt: float | None = None
    if math.isfinite(z):
        alt = float(z) if relative else float(z) - home.alt_m
    if math.isfinite(speed) and speed > 0 and not vehicle.change_speed(speed):
        return Outcome(ml.MAV_RESULT_DENIED)
    if flags & ml.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE \
            and int(vehicle.mode) != mav.PlaneMode.GUIDED \
            and not vehicle.set_mode(mav.PlaneMode.GUIDED, t):
        return Outcome(ml.MAV_RESULT_FAILED)
    ok = vehicle.reposition(n, e, alt, t)
    return Outcome(ml.MAV_RESULT_ACCEPTED if ok else ml.MAV_RESULT_FAILED)


def _do_set_home(link: LinkContext, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    """MAV_CMD_DO_SET_HOME as ArduPilot: param1 1 (or no location given) = the current position;
    param1 0 = param5/6 lat/lon and param7 altitude (COMMAND_LONG: AMSL; COMMAND_INT: its frame;
    NaN = the origin's altitude). The RTL target moves there; HOME_POSITION goes to every channel.
    DENIED: param1 other than 0/1, location out of range; FAILED: farther than HOME_MAX_DISTANCE_M."""
    vehicle, home = link.vehicle, link.home
    use_current = as_int(p[0], 0, 1)
    relative = _global_frame(frame) if frame is not None else False
    loc = _location(p, frame)
    if use_current or loc is None:
        tel = vehicle.telemetry()
        n, e, d = (float(c) for c in tel.pos_ned_m)
    else:
        n, e, _ = mav.global_to_ned(home, loc[0], loc[1], None)
        z = p[6]
        if not math.isfinite(z):
            d = 0.0
        elif relative:
            d = float(vehicle.home_ned_m[2]) - float(z)
        else:
            d = home.alt_m - float(z)
    if math.hypot(n, e) > HOME_MAX_DISTANCE_M:
        return Outcome(ml.MAV_RESULT_FAILED)
    return Outcome(ml.MAV_RESULT_ACCEPTED if vehicle.set_home((n, e, d), t) else ml.MAV_RESULT_FAILED)


#: MAV_CMD -> handler.
COMMANDS: dict[int, CommandHandler] = {
    ml.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    ml.MAV_CMD_DO_SET_MODE: _do_set_mode,
    ml.MAV_CMD_NAV_RETURN_TO_LAUNCH: _return_to_launch,
    ml.MAV_CMD_NAV_LOITER_UNLIM: _loiter_unlim,
    ml.MAV_CMD_DO_REPOSITION: _reposition,
    ml.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    ml.MAV_CMD_DO_SET_HOME: _do_set_home,
    ml.MAV_CMD_GET_HOME_POSITION: _get_home_position,
    ml.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    ml.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    ml.MAV_CMD_REQUEST_MESSAGE: _request_message,
    ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_autopilot_capabilities,
}


def run_command(link: LinkContext, ch: Channel, t: float, command: int, p: CommandParams,
                frame: int | None) -> None:
    """Run one command: COMMAND_ACK with its result, then its follow-up messages. A parameter the
    handler cannot use (:class:`Denied`) is answered DENIED; any other exception FAILED, then re-raised
    for the link to count and log."""
    link.stats.commands += 1
    handler = COMMANDS.get(command)
    if handler is None:
        ack(link, ch, command, ml.MAV_RESULT_UNSUPPORTED)
        return
    try:
        outcome = handler(link, ch, t, p, frame)
    except Denied:
        outcome = Outcome(ml.MAV_RESULT_DENIED)
    except Exception:
        ack(link, ch, command, ml.MAV_RESULT_FAILED)
        raise
    ack(link, ch, command, outcome.result)
    for m in outcome.replies:
        link.reply(m, ch)


def on_command_long(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    run_command(link, ch, t, msg.command, p, None)


def on_command_int(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
    run_command(link, ch, t, msg.command, p, msg.frame)
