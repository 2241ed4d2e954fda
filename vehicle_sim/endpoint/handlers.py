"""The inbound message table of a simulated vehicle: message type -> handler.

:data:`HANDLERS` maps a pymavlink message type name to ``handler(link, msg, channel, t)``;
:class:`vehicle_sim.endpoint.link.VehicleLink` dispatches every accepted message addressed to the vehicle
through it (a handler's exception is logged and survived there). Types in :data:`IGNORED_TYPES`
are received and deliberately dropped; any other type is counted ``rx_unhandled`` and logged once.

Behaviour of the handlers defined here (parameters: :mod:`vehicle_sim.endpoint.param_protocol`; commands:
:mod:`vehicle_sim.endpoint.commands`):

* HEARTBEAT from another system: feeds the GCS failsafe (only MAV_GCS_SYSID counts, see the vehicle);
* SET_MODE: custom mode -> ArduPlane mode, acknowledged with a COMMAND_ACK whose command is the
  message id (as ArduPilot);
* SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED only) and SET_POSITION_TARGET_GLOBAL_INT
  (global or relative altitude frames): the type mask picks position / velocity / acceleration, and
  a vector with a non-finite component counts as ignored (so the POSITION_TARGET_LOCAL_NED echo
  reports what is flown); a used GLOBAL_INT position outside +-90 / +-180 deg refuses the setpoint;
  accepted only in GUIDED (counted ``setpoints_accepted``/``setpoints_rejected``);
* REQUEST_DATA_STREAM: a group's streams at a rate on the sender's channel
  (:data:`vehicle_sim.endpoint.streams.STREAM_GROUPS`);
* TIMESYNC (tc1 = 0): answered with our time in ns; AUTOPILOT_VERSION_REQUEST: AUTOPILOT_VERSION;
* MISSION_REQUEST_LIST: an empty mission (no mission storage) so a GCS's download completes;
* FILE_TRANSFER_PROTOCOL: NAK at once (no MAVLink FTP; MAVProxy then falls back to
  PARAM_REQUEST_LIST instead of waiting for its FTP timeout);
* SETUP_SIGNING: ignored (logged once): the key comes from the key file.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from protocol import mavlink as mav
from protocol.link.peers import Channel
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.endpoint import commands, param_protocol, streams
from vehicle_sim.endpoint.context import LinkContext
from vehicle_sim.model.vehicle import Setpoint

__all__ = ["HANDLERS", "IGNORED_TYPES", "Handler", "announce_home"]

log = logging.getLogger("vehicle_sim.handlers")

Handler = Callable[["LinkContext", ml.MAVLink_message, Channel, float], None]

#: Messages we receive and deliberately do nothing with (no "unhandled" log for them).
IGNORED_TYPES = frozenset(
    {"SYSTEM_TIME", "RADIO_STATUS", "COMMAND_ACK", "PARAM_VALUE", "STATUSTEXT", "MISSION_ACK",
     "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD", "SYS_STATUS",
     "POSITION_TARGET_LOCAL_NED", "MESSAGE_INTERVAL", "AUTOPILOT_VERSION", "PING", "RC_CHANNELS",
     "GPS_RAW_INT", "EXTENDED_SYS_STATE", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"}
)

_FTP_NAK = 129
_FTP_FILE_NOT_FOUND, _FTP_UNKNOWN_COMMAND = 10, 7
_FTP_OPEN_OPCODES = (4, 6, 13)  # OpenFileRO, CreateFile, OpenFileWO


def on_heartbeat(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    src = msg.get_srcSystem()
    if src != link.sysid:
        link.vehicle.on_gcs_heartbeat(src, t)


def on_timesync(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    if msg.tc1 == 0:
        link.reply(ml.MAVLink_timesync_message(int(t * 1e9), msg.ts1), ch)


def on_setup_signing(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    if link.log_once("SETUP_SIGNING"):
        log.warning("vehicle %d: SETUP_SIGNING over the air ignored: the key comes from the key file",
                    link.sysid)


def on_file_transfer_protocol(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    # NAK payload: seq+1, session, opcode 129 (NAK), size 1, req_opcode, burst 0, pad, offset 0,
    # data[0] = error (10 FileNotFound for the open commands, 7 UnknownCommand otherwise).
    req = bytes(msg.payload)
    if len(req) < 12:
        return
    seq = int.from_bytes(req[0:2], "little")
    opcode = req[3]
    error = _FTP_FILE_NOT_FOUND if opcode in _FTP_OPEN_OPCODES else _FTP_UNKNOWN_COMMAND
    payload = bytearray(251)
    payload[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
    payload[2] = req[2]
    payload[3] = _FTP_NAK
    payload[4] = 1
    payload[5] = opcode
    payload[12] = error
    link.reply(ml.MAVLink_file_transfer_protocol_message(0, ch.src_sysid, ch.src_compid, list(payload)), ch)


def on_mission_request_list(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    link.reply(ml.MAVLink_mission_count_message(ch.src_sysid, ch.src_compid, 0,
                                                getattr(msg, "mission_type", 0)), ch)


def on_autopilot_version_request(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    link.reply(streams.autopilot_version(link), ch)


def on_set_mode(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    if msg.base_mode & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        result = commands.set_mode_result(link, msg.custom_mode, t)
    else:
        result = ml.MAV_RESULT_DENIED
    commands.ack(link, ch, ml.MAVLINK_MSG_ID_SET_MODE, result)


def on_request_data_stream(link: LinkContext, msg: ml.MAVLink_message, ch: Channel, t: float) -> None:
    group = streams.STREAM_GROUPS.get(msg.req_stream_id)
    if group is None:
        return
    link.schedule.set_group_rate(ch, group, msg.req_message_rate if msg.start_stop else 0, t)


# -------------------------------------------------------------------------------- setpoints

Vec3 = tuple[float, float, float]


def _finite3(v: Vec3) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


def _setpoint(mask: int, pos: Vec3, vel: Vec3, acc: Vec3, yaw: float) -> Setpoint:
    """The setpoint the mask enables; a vector with a NaN/inf component is ignored as if masked."""
    use_yaw = not (mask & mav.PositionTargetTypemask.YAW_IGNORE) and math.isfinite(yaw)
    return Setpoint(
        pos_ned_m=pos if mav.uses_position(mask) and _finite3(pos) else None,
        vel_ned_mps=vel if mav.uses_velocity(mask) and _finite3(vel) else None,
        acc_ned_mps2=acc if mav.uses_acceleration(mask) and _finite3(acc) else None,
        yaw_rad=yaw if use_yaw else None,
    )


def _apply_setpoint(link: LinkContext, sp: Setpoint, t: float) -> None:
    if link.vehicle.on_setpoint(sp, t):
        link.stats.setpoints_accepted += 1
    else:
        link.stats.setpoints_rejected += 1


def on_set_position_target_local_ned(link: LinkContext, msg: ml.MAVLink_message, ch: Channel,
                                     t: float) -> None:
    if msg.coordinate_frame != ml.MAV_FRAME_LOCAL_NED:
        link.stats.setpoints_rejected += 1
        return
    sp = _setpoint(int(msg.type_mask), (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz),
                   (msg.afx, msg.afy, msg.afz), msg.yaw)
    _apply_setpoint(link, sp, t)


def on_set_position_target_global_int(link: LinkContext, msg: ml.MAVLink_message, ch: Channel,
                                      t: float) -> None:
    home = link.home
    if msg.coordinate_frame in (ml.MAV_FRAME_GLOBAL, ml.MAV_FRAME_GLOBAL_INT):
        down = home.alt_m - msg.alt
    elif msg.coordinate_frame in (ml.MAV_FRAME_GLOBAL_RELATIVE_ALT, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        down = -msg.alt
    else:
        link.stats.setpoints_rejected += 1
        return
    mask = int(msg.type_mask)
    lat, lon = mav.e7_to_deg(msg.lat_int), mav.e7_to_deg(msg.lon_int)
    if mav.uses_position(mask):
        try:
            commands.lat_lon_deg(lat, lon)
        except commands.Denied:
            link.stats.setpoints_rejected += 1
            if link.log_once("setpoint_global_range"):
                log.info("vehicle %d: SET_POSITION_TARGET_GLOBAL_INT at %.7f/%.7f deg refused (logged once)",
                         link.sysid, lat, lon)
            return
        n, e, _ = mav.global_to_ned(home, lat, lon, None)
    else:
        n = e = 0.0  # not used: the mask ignores the position
    sp = _setpoint(mask, (n, e, down), (msg.vx, msg.vy, msg.vz),
                   (msg.afx, msg.afy, msg.afz), msg.yaw)
    _apply_setpoint(link, sp, t)


def announce_home(link: LinkContext) -> None:
    """After each home change (DO_SET_HOME): HOME_POSITION and GPS_GLOBAL_ORIGIN to every
    channel, as ArduPilot's ``AP_AHRS::set_home`` sends MSG_HOME and MSG_ORIGIN to all links.
    Called by the link after every physics step (an attribute test when nothing changed)."""
    if link.vehicle.take_home_change():
        for m in commands.home_messages(link):
            link.broadcast(m)


#: Message type -> handler.
HANDLERS: dict[str, Handler] = {
    "HEARTBEAT": on_heartbeat,
    "PARAM_REQUEST_LIST": param_protocol.on_param_request_list,
    "PARAM_REQUEST_READ": param_protocol.on_param_request_read,
    "PARAM_SET": param_protocol.on_param_set,
    "COMMAND_LONG": commands.on_command_long,
    "COMMAND_INT": commands.on_command_int,
    "SET_MODE": on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": on_set_position_target_local_ned,
    "SET_POSITION_TARGET_GLOBAL_INT": on_set_position_target_global_int,
    "REQUEST_DATA_STREAM": on_request_data_stream,
    "TIMESYNC": on_timesync,
    "AUTOPILOT_VERSION_REQUEST": on_autopilot_version_request,
    "MISSION_REQUEST_LIST": on_mission_request_list,
    "SETUP_SIGNING": on_setup_signing,
    "FILE_TRANSFER_PROTOCOL": on_file_transfer_protocol,
}
