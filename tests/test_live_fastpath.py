"""The ground station's setpoint hot path packs SET_POSITION_TARGET_LOCAL_NED with a precomputed struct
layout (protocol.mavlink.FrameEncoder): byte for byte what pymavlink's ``msg.pack`` gives, signed or not,
sequence numbers advancing the same way."""

from __future__ import annotations

import pytest

from gcs.links import fleet_link
from gcs.links.fleet_link import FleetLink
from protocol.mavlink import make_codec, mavlink2

KEY = bytes(range(32))
WALL = 1_800_000_000.0


def _msg(k: int) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        1000 + k, 3, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0x0C00, 12.5 + k, -7.25, -100.0, 31.4, -0.5, 0.0,
        1.5, -4.9, 0.0, 0.7853981, 0.0)


@pytest.mark.parametrize("key", [None, KEY])
def test_fast_setpoint_frames_equal_pymavlink_pack(key: bytes | None) -> None:
    link = FleetLink([1, 2, 3], signing_key=key, wall_clock=lambda: WALL)
    ref = make_codec(255, 190, signing_key=key)
    if key is not None:  # the link keeps its signing timestamp at the wall clock: start the reference there
        link.encode(_msg(0))
        ref.signing.timestamp = link._tx.codec.signing.timestamp
        ref.seq = link._tx.codec.seq
    for k in range(1, 300):  # across the sequence-number wrap
        msg = _msg(k)
        fast = link.encode(msg)
        slow = msg.pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert fast == slow, k
        fields = (1000 + k, 3, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0x0C00, 12.5 + k, -7.25, -100.0, 31.4, -0.5,
                  0.0, 1.5, -4.9, 0.0, 0.7853981, 0.0)
        direct = link.encode_fields(fleet_link._SETPOINT_ENCODER, *fields)
        slow2 = _msg(k).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert direct == slow2, k
    assert type(_msg(0)) in link._fast  # the fast path really is the one taken


def test_other_messages_still_go_through_pymavlink() -> None:
    link = FleetLink([1], wall_clock=lambda: WALL)
    ref = make_codec(255, 190)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    assert link.encode(hb) == hb.pack(ref)
