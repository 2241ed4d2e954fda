"""COMMAND_LONG / COMMAND_INT of a simulated vehicle: the command table (command id -> handler).

Every command gets a COMMAND_ACK (to the sender, ``target_system``/``component`` = its ids) and then
the handler's follow-up messages; a command not in :data:`COMMANDS` is answered
MAV_RESULT_UNSUPPORTED. A handler that raises sends nothing (the dispatcher counts a handler
error and survives). The seven parameters arrive as floats; COMMAND_INT's x/y (param5/6) are its
int32 fields and ``frame`` its coordinate frame (None for COMMAND_LONG).

| command | result |
|---|---|
| COMPONENT_ARM_DISARM | param1 0/1; DENIED otherwise; FAILED if the vehicle refuses (disarm in flight) |
| DO_SET_MODE | param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 an implemented ArduPlane mode |
| NAV_RETURN_TO_LAUNCH, NAV_LOITER_UNLIM | RTL, LOITER |
| DO_REPOSITION | guided loiter at a position (:func:`_reposition`) |
| DO_CHANGE_SPEED | param2 m/s within AIRSPEED_MIN..MAX (< 0: no change, accepted) |
| SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL | per channel; producible streams only (vehicle_sim.streams) |
| REQUEST_MESSAGE | one message of a producible stream now (FAILED when it has nothing to send) |
| REQUEST_AUTOPILOT_CAPABILITIES | AUTOPILOT_VERSION |
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from protocol import mavlink as mav
from protocol.link.peers import Channel
from protocol.mavlink import mavlink2 as ml
from vehicle_sim import streams

if TYPE_CHECKING:
    from vehicle_sim.link import VehicleLink

__all__ = ["COMMANDS", "CommandParams", "Outcome", "ack", "on_command_int", "on_command_long", "run_command",
           "set_mode_result"]

_INT32_MAX = 2**31 - 1

#: param1..param7 (COMMAND_INT: param1..4, x, y, z).
CommandParams = tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True)
class Outcome:
    """A command's MAV_RESULT and the messages sent after its COMMAND_ACK."""

    result: int
    replies: tuple[ml.MAVLink_message, ...] = ()


CommandHandler = Callable[["VehicleLink", Channel, float, CommandParams, "int | None"], Outcome]


def ack(link: VehicleLink, ch: Channel, command: int, result: int) -> None:
    link.reply(ml.MAVLink_command_ack_message(command, result, 0, 0, ch.src_sysid, ch.src_compid), ch)


def set_mode_result(link: VehicleLink, mode: int, t: float) -> int:
    """Switch to ArduPlane mode number ``mode``: DENIED unless implemented, FAILED if refused."""
    try:
        m = mav.PlaneMode(int(mode))
    except ValueError:
        return ml.MAV_RESULT_DENIED
    if m not in mav.SUPPORTED_MODES:
        return ml.MAV_RESULT_DENIED
    return ml.MAV_RESULT_ACCEPTED if link.vehicle.set_mode(m, t) else ml.MAV_RESULT_FAILED


# ------------------------------------------------------------------------------------ handlers


def _arm_disarm(link: VehicleLink, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    if p[0] not in (0.0, 1.0):
        return Outcome(ml.MAV_RESULT_DENIED)
    return Outcome(ml.MAV_RESULT_ACCEPTED if link.vehicle.arm(p[0] == 1.0, t) else ml.MAV_RESULT_FAILED)


def _do_set_mode(link: VehicleLink, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    if int(p[0]) & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and math.isfinite(p[1]):
        return Outcome(set_mode_result(link, int(p[1]), t))
    return Outcome(ml.MAV_RESULT_DENIED)


def _return_to_launch(link: VehicleLink, ch: Channel, t: float, p: CommandParams,
                      frame: int | None) -> Outcome:
    return Outcome(set_mode_result(link, mav.PlaneMode.RTL, t))


def _loiter_unlim(link: VehicleLink, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    return Outcome(set_mode_result(link, mav.PlaneMode.LOITER, t))


def _change_speed(link: VehicleLink, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    speed = p[1]
    if not math.isfinite(speed):
        return Outcome(ml.MAV_RESULT_DENIED)
    if speed < 0:  # -1 / -2: no change
        return Outcome(ml.MAV_RESULT_ACCEPTED)
    if speed == 0:
        return Outcome(ml.MAV_RESULT_DENIED)
    return Outcome(ml.MAV_RESULT_ACCEPTED if link.vehicle.change_speed(speed) else ml.MAV_RESULT_DENIED)


def _set_message_interval(link: VehicleLink, ch: Channel, t: float, p: CommandParams,
                          frame: int | None) -> Outcome:
    """param1 message id, param2 interval in us: 0 = default, < 0 = off; restarts the stream now."""
    if not (math.isfinite(p[0]) and math.isfinite(p[1])):
        return Outcome(ml.MAV_RESULT_DENIED)
    mid, us = int(p[0]), int(p[1])
    if mid not in streams.STREAMS_BY_ID:
        return Outcome(ml.MAV_RESULT_DENIED)
    link.schedule.set_interval(ch, mid, None if us == 0 else math.inf if us < 0 else us * 1e-6, t)
    return Outcome(ml.MAV_RESULT_ACCEPTED)


def _get_message_interval(link: VehicleLink, ch: Channel, t: float, p: CommandParams,
                          frame: int | None) -> Outcome:
    """MESSAGE_INTERVAL: the interval in us on this channel, -1 = off, 0 = not producible."""
    mid = int(p[0]) if math.isfinite(p[0]) else -1
    if mid in streams.STREAMS_BY_ID:
        iv = link.schedule.interval(ch, mid)
        us = -1 if math.isinf(iv) else round(iv * 1e6)
    else:
        us = 0
    return Outcome(ml.MAV_RESULT_ACCEPTED, (ml.MAVLink_message_interval_message(mid & 0xFFFF, us),))


def _request_message(link: VehicleLink, ch: Channel, t: float, p: CommandParams,
                     frame: int | None) -> Outcome:
    mid = int(p[0]) if math.isfinite(p[0]) else -1
    stream = streams.STREAMS_BY_ID.get(mid)
    if stream is None:
        return Outcome(ml.MAV_RESULT_UNSUPPORTED)
    msgs = streams.messages(stream, link, link.vehicle.telemetry())
    return Outcome(ml.MAV_RESULT_ACCEPTED, tuple(msgs)) if msgs else Outcome(ml.MAV_RESULT_FAILED)


def _request_autopilot_capabilities(link: VehicleLink, ch: Channel, t: float, p: CommandParams,
                                    frame: int | None) -> Outcome:
    return Outcome(ml.MAV_RESULT_ACCEPTED, (streams.autopilot_version(link),))


def _reposition(link: VehicleLink, ch: Channel, t: float, p: CommandParams, frame: int | None) -> Outcome:
    """Guided loiter at (param5, param6) -- COMMAND_LONG: degrees (degE7 tolerated), altitude
    relative to home; COMMAND_INT: degE7 in a GLOBAL(_RELATIVE_ALT)(_INT) frame, INT32_MAX or 0/0 =
    the current position -- with param1 > 0 a new cruise speed and param2's
    MAV_DO_REPOSITION_FLAGS_CHANGE_MODE a switch to GUIDED first."""
    speed, flags = p[0], p[1]
    vehicle, home = link.vehicle, link.home
    tel = vehicle.telemetry()
    cur_n, cur_e = float(tel.pos_ned_m[0]), float(tel.pos_ned_m[1])
    x, y, z = p[4], p[5], p[6]
    lat: float | None
    lon: float | None
    if frame is None:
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
            return Outcome(ml.MAV_RESULT_DENIED)
        if int(x) == _INT32_MAX or int(y) == _INT32_MAX or (x == 0 and y == 0):
            lat = lon = None
        else:
            lat, lon = mav.e7_to_deg(int(x)), mav.e7_to_deg(int(y))
    if lat is not None and lon is not None:
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return Outcome(ml.MAV_RESULT_DENIED)
        n, e, _ = mav.global_to_ned(home, lat, lon, None)
    else:
        n, e = cur_n, cur_e
    alt: float | None = None
    if math.isfinite(z):
        alt = float(z) if relative else float(z) - home.alt_m
    if math.isfinite(speed) and speed > 0 and not vehicle.change_speed(speed):
        return Outcome(ml.MAV_RESULT_DENIED)
    if (int(flags) if math.isfinite(flags) else 0) & ml.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE \
            and int(vehicle.mode) != mav.PlaneMode.GUIDED \
            and not vehicle.set_mode(mav.PlaneMode.GUIDED, t):
        return Outcome(ml.MAV_RESULT_FAILED)
    ok = vehicle.reposition(n, e, alt, t)
    return Outcome(ml.MAV_RESULT_ACCEPTED if ok else ml.MAV_RESULT_FAILED)


#: MAV_CMD -> handler.
COMMANDS: dict[int, CommandHandler] = {
    ml.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    ml.MAV_CMD_DO_SET_MODE: _do_set_mode,
    ml.MAV_CMD_NAV_RETURN_TO_LAUNCH: _return_to_launch,
    ml.MAV_CMD_NAV_LOITER_UNLIM: _loiter_unlim,
    ml.MAV_CMD_DO_REPOSITION: _reposition,
    ml.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    ml.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    ml.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    ml.MAV_CMD_REQUEST_MESSAGE: _request_message,
    ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_autopilot_capabilities,
}


def run_command(link: VehicleLink, ch: Channel, t: float, command: int, p: CommandParams,
                frame: int | None) -> None:
    """Run one command: COMMAND_ACK with its result, then its follow-up messages."""
    link.stats.commands += 1
    handler = COMMANDS.get(command)
    outcome = handler(link, ch, t, p, frame) if handler is not None else Outcome(ml.MAV_RESULT_UNSUPPORTED)
    ack(link, ch, command, outcome.result)
    for m in outcome.replies:
        link.reply(m, ch)


def on_command_long(link: VehicleLink, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    run_command(link, ch, t, msg.command, p, None)


def on_command_int(link: VehicleLink, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
    run_command(link, ch, t, msg.command, p, msg.frame)
