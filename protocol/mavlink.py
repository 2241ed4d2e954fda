"""MAVLink 2 contract shared by the simulated vehicles and the ground station.

This module is the codec and the vocabulary of the wire; it opens no socket and holds no control math.

* Codec: pymavlink's generated ``ardupilotmega`` dialect (MAVLink 2), used as a pure packer/parser
  (``MAVLink(None, ...)``, ``parse_buffer``, ``msg.pack(mav)``). It is imported explicitly from
  ``pymavlink.dialects.v20`` so the ``MAVLINK20``/``MAVLINK_DIALECT`` environment variables never matter.
* The vocabulary (ids, ArduPlane modes, type masks, frames, parameter names) lives in the pure
  :mod:`protocol.ardupilot` and is re-exported here: I/O code needs one import, and the pure cores
  never load pymavlink.
"""

from __future__ import annotations

import hashlib
import operator
import struct
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.ardupilot import (  # re-exported vocabulary
    AIRSPEED_CRUISE,
    AIRSPEED_MAX,
    AIRSPEED_MIN,
    DEFAULT_HOME,
    EARTH_RADIUS_M,
    FS_GCS_ENABL,
    FS_LONG_ACTN,
    FS_LONG_TIMEOUT,
    GCS_SYSID_DEFAULT,
    GUID_TIMEOUT,
    MAV_GCS_SYSID,
    SIGNING_REQUIRE,
    SIM_FLT_MU_B,
    SIM_FLT_MU_P,
    SIM_FLT_PERIOD,
    SIM_FLT_START,
    SIM_FLT_T0,
    SIM_FLT_TYPE,
    SIM_LINK_CUT,
    SIM_LINK_CUT_S,
    SIM_SAT_B_MAX,
    SIM_SAT_ENABLE,
    SIM_SAT_P_MAX,
    SUPPORTED_MODES,
    SYSID_THISMAV,
    TYPE_MASK_POS,
    TYPE_MASK_POS_VEL,
    TYPE_MASK_POS_VEL_ACC,
    TYPE_MASK_VEL,
    VEHICLE_COMPID,
    WP_LOITER_RAD,
    Home,
    PlaneMode,
    PositionTargetTypemask,
    deg_to_e7,
    e7_to_deg,
    global_to_ned,
    mode_from_name,
    mode_name,
    ned_to_global,
    ned_to_paper,
    ned_vel_to_paper,
    paper_to_ned,
    paper_vel_to_ned,
    psi_v_from_yaw,
    uses_acceleration,
    uses_position,
    uses_velocity,
    wrap_pi,
    yaw_from_psi_v,
)

__all__ = [
    "AIRSPEED_CRUISE",
    "AIRSPEED_MAX",
    "AIRSPEED_MIN",
    "DEFAULT_HOME",
    "EARTH_RADIUS_M",
    "FS_GCS_ENABL",
    "FS_LONG_ACTN",
    "FS_LONG_TIMEOUT",
    "GCS_SYSID_DEFAULT",
    "GUID_TIMEOUT",
    "MAV_GCS_SYSID",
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
    "FrameEncoder",
    "Home",
    "PlaneMode",
    "PositionTargetTypemask",
    "deg_to_e7",
    "e7_to_deg",
    "global_to_ned",
    "make_codec",
    "mavlink2",
    "mode_from_name",
    "mode_name",
    "ned_to_global",
    "ned_to_paper",
    "ned_vel_to_paper",
    "paper_to_ned",
    "paper_vel_to_ned",
    "psi_v_from_yaw",
    "signing_timestamp",
    "uses_acceleration",
    "uses_position",
    "uses_velocity",
    "wrap_pi",
    "yaw_from_psi_v",
]

# ------------------------------------------------------------------------------------------- codec

#: Start-of-frame marker of MAVLink 2 frames.
MAVLINK2_STX = 0xFD
#: Signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC (MAVLink signing spec).
_SIGNING_EPOCH_UNIX_S = 1420070400.0


def signing_timestamp(unix_time_s: float) -> int:
    """MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC) for a Unix time in seconds."""
    return max(0, int((unix_time_s - _SIGNING_EPOCH_UNIX_S) * 100_000))


def make_codec(
    sysid: int,
    compid: int = VEHICLE_COMPID,
    *,
    signing_key: bytes | None = None,
    link_id: int = 0,
    initial_timestamp: int | None = None,
    allow_unsigned_callback: Callable[[mavlink2.MAVLink, int], bool] | None = None,
) -> mavlink2.MAVLink:
    """A MAVLink 2 packer/parser for one endpoint: ``MAVLink(None, sysid, compid)``, robust parsing.

    With ``signing_key`` (32 bytes, e.g. SHA-256 of a passphrase) outgoing frames are signed
    (``link_id`` goes into the signature) and incoming frames must carry a valid signature unless
    ``allow_unsigned_callback(mav, msgid)`` returns True. The signing timestamp starts at
    ``initial_timestamp`` (10 us units since 2015-01-01) or, when None, at the current wall-clock
    time (the signing spec requires timestamps to increase across restarts).
    """
    if not (1 <= sysid <= 255):
        raise ValueError(f"sysid must be in 1..255, got {sysid}")
    if not (0 <= compid <= 255):
        raise ValueError(f"compid must be in 0..255, got {compid}")
    if not (0 <= link_id <= 255):
        raise ValueError(f"link_id must be in 0..255, got {link_id}")
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    if mavlink2.WIRE_PROTOCOL_VERSION != "2.0" or mav.protocol_marker != MAVLINK2_STX:
        raise RuntimeError("pymavlink v20 dialect does not speak MAVLink 2")  # pragma: no cover
    if signing_key is not None:
        key = bytes(signing_key)
        if len(key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(key)}")
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = (
            signing_timestamp(time.time()) if initial_timestamp is None else int(initial_timestamp)
        )
        mav.signing.allow_unsigned_callback = allow_unsigned_callback
    return mav


_FRAME_HEADER = struct.Struct("<BBBBBBBHB")
_FRAME_CRC = struct.Struct("<H")
_SIGN_BLOCK = struct.Struct("<BQ")
_MCRF4XX: Callable[[bytes, int], int] | None = getattr(mavlink2, "mcrf4xx", None)


def _crc16(data: bytes) -> int:
    """CRC-16/MCRF4XX of ``data`` (the MAVLink X.25 checksum), pymavlink's fastcrc path when present."""
    if _MCRF4XX is not None:
        return int(_MCRF4XX(data, 0xFFFF))
    return int(mavlink2.x25crc(data).crc)  # pragma: no cover - pymavlink without fastcrc


class FrameEncoder:
    """Packs one message type straight into a MAVLink 2 frame, byte for byte what
    ``mavlink2.MAVLink_<type>_message(*fields).pack(mav)`` returns (trailing-zero truncation,
    CRC with the type's crc_extra, signing when ``mav`` signs), without building a message object.

    For the telemetry hot path of the vehicles: ``pack(mav, *fields)`` takes the fields in the
    message constructor's order (extension fields included, no defaults) and, like ``msg.pack``,
    does not advance ``mav.seq`` (the caller does). Only types without array fields.
    """

    __slots__ = ("_crc_extra", "_id_hi", "_id_lo", "_payload", "_wire", "msgid", "msgname")

    def __init__(self, msg_cls: type[mavlink2.MAVLink_message]) -> None:
        if any(getattr(msg_cls, "array_lengths", ())):
            raise ValueError(f"{msg_cls.msgname}: FrameEncoder does not pack array fields")
        names = list(msg_cls.fieldnames)
        ordered = list(msg_cls.ordered_fieldnames)
        wire = tuple(names.index(n) for n in ordered)
        self.msgid: int = int(msg_cls.id)
        self.msgname: str = str(msg_cls.msgname)
        self._payload = struct.Struct(msg_cls.unpacker.format)
        # the constructor -> wire order permutation as one C call (a generator here costs ~3 us a frame)
        self._wire: Callable[[tuple[float, ...]], tuple[float, ...]] | None = (
            None if wire == tuple(range(len(names))) else operator.itemgetter(*wire))
        self._crc_extra = bytes([msg_cls.crc_extra])
        self._id_lo, self._id_hi = self.msgid & 0xFFFF, self.msgid >> 16

    def pack(self, mav: mavlink2.MAVLink, *fields: float) -> bytes:
        if self._wire is not None:
            fields = self._wire(fields)
        payload = self._payload.pack(*fields)
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        signing = mav.signing
        signed = bool(signing.sign_outgoing)
        frame = _FRAME_HEADER.pack(MAVLINK2_STX, plen, mavlink2.MAVLINK_IFLAG_SIGNED if signed else 0, 0,
                                   mav.seq, mav.srcSystem, mav.srcComponent, self._id_lo, self._id_hi)
        frame += payload[:plen]
        crc = _crc16(frame[1:] + self._crc_extra)
        frame += _FRAME_CRC.pack(crc)
        if signed:
            frame += _SIGN_BLOCK.pack(signing.link_id, signing.timestamp)[:7]
            frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
            signing.timestamp += 1
        return frame


