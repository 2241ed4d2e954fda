"""vehicle_sim.endpoint.streams: one registry entry per stream; the fast frame and the slow builder agree."""

from __future__ import annotations

import dataclasses

import pytest

from protocol import ardupilot
from protocol import mavlink as mav
from protocol.link import Encoder
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.config import TelemetryRates
from vehicle_sim.endpoint import streams
from vehicle_sim.endpoint.link import VehicleLink
from vehicle_sim.model.vehicle import Setpoint, SimVehicle, Telemetry, line_formation

KEY = bytes(range(1, 33))


def _samples(link: VehicleLink) -> list[Telemetry]:
    """Telemetry of a few distinct states: plain GUIDED, a setpoint with every part, a failsafe."""
    v = link.vehicle
    out = []
    for k in range(1, 40):
        v.step(k * 0.01, 0.01)
    out.append(v.telemetry())
    v.on_setpoint(Setpoint(pos_ned_m=(500.0, -20.0, -100.0), vel_ned_mps=(31.0, 2.0, 0.0),
                           acc_ned_mps2=(0.1, -0.2, 0.0), yaw_rad=0.3), 0.4)
    for k in range(40, 60):
        v.step(k * 0.01, 0.01)
    out.append(v.telemetry())
    v.on_setpoint(Setpoint(pos_ned_m=None, vel_ned_mps=(31.0, 0.0, 0.0), acc_ned_mps2=None, yaw_rad=None),
                  0.6)
    out.append(v.telemetry())
    failsafe = dataclasses.replace(out[-1], failsafe="gcs", mode=int(mav.PlaneMode.RTL), armed=False)
    out.append(failsafe)
    return out


@pytest.mark.parametrize("key", [None, KEY])
def test_fast_frame_is_byte_identical_to_the_slow_builder_for_every_stream(key: bytes | None) -> None:
    link = VehicleLink(SimVehicle(4, initial=line_formation(4)[3]), home=mav.DEFAULT_HOME, stream_rates_hz={},
                       send=lambda b, a: None, signing_key=key, wall_clock=lambda: 1.7e9 + 0.123456)
    link.stats.rx_datagrams, link.stats.rx_invalid_datagrams, link.stats.rx_bad_crc = 40, 7, 3
    link.load = 0.37
    fast_streams = [s for s in streams.STREAMS if s.fast is not None]
    assert {s.name for s in fast_streams} >= {"HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                                              "ATTITUDE", "VFR_HUD", "GPS_RAW_INT", "SYS_STATUS"}
    compared = 0
    for tel in _samples(link):
        for stream in streams.STREAMS:
            slow = Encoder(mav.make_codec(4, signing_key=key, link_id=2, initial_timestamp=777))
            fast = Encoder(mav.make_codec(4, signing_key=key, link_id=2, initial_timestamp=777))
            slow.codec.seq = fast.codec.seq = 200
            expected = [slow.encode(m) for m in streams.messages(stream, link, tel)]
            assert streams.frames(stream, link, tel, fast) == expected, stream.name
            if stream.fast is not None and expected:
                compared += 1
    assert compared >= 4 * (len(fast_streams) - 1)  # POSITION_TARGET has nothing to send without a setpoint


def test_only_streams_with_arrays_or_several_messages_take_the_slow_path() -> None:
    for s in streams.STREAMS:
        has_arrays = any(s.msg_cls.array_lengths)
        assert (s.fast is None) == (has_arrays or s.multi), s.name
        assert s.msgid == s.msg_cls.id and s.name == s.msg_cls.msgname


def test_registry_ids_order_and_rate_fields_match_the_config() -> None:
    assert streams.STREAM_IDS[0] == ml.MAVLINK_MSG_ID_HEARTBEAT  # first frame of a coalesced datagram
    assert len(set(streams.STREAM_IDS)) == len(streams.STREAMS)
    hz_fields = {n for n in TelemetryRates.model_fields if n.endswith("_hz")}
    used = {s.rate_field for s in streams.STREAMS if s.rate_field is not None}
    assert used == hz_fields  # every stream rate is configurable, every rate feeds a stream
    rates = streams.default_rates_hz(
        TelemetryRates.model_validate({"local_position_hz": 25.0, "heartbeat_hz": 0.0}))
    assert set(rates) == set(streams.STREAM_IDS)
    assert rates[ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == 25.0 and rates[ml.MAVLINK_MSG_ID_HEARTBEAT] == 0.0
    assert rates[ml.MAVLINK_MSG_ID_HOME_POSITION] == 0.0 and rates[ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION] == 0.0


def test_stream_groups_come_from_protocol_ardupilot() -> None:
    for gid, ids in ardupilot.DATA_STREAM_GROUPS.items():
        assert streams.STREAM_GROUPS[gid] == ids  # the vehicle produces every message of every group
    for s in streams.STREAMS:
        expected = [g for g, ids in ardupilot.DATA_STREAM_GROUPS.items()
                    if g != ardupilot.MAV_DATA_STREAM_ALL and s.msgid in ids]
        assert s.group == (expected[0] if expected else None), s.name
    assert streams.STREAMS_BY_ID[ml.MAVLINK_MSG_ID_GPS_RAW_INT].group == ml.MAV_DATA_STREAM_EXTENDED_STATUS
    assert streams.STREAMS_BY_ID[ml.MAVLINK_MSG_ID_HEARTBEAT].group is None


def test_uids_are_unique_per_vehicle_and_fleet() -> None:
    uids = {streams.vehicle_uid(f, s)[0] for f in ("a", "b") for s in range(1, 101)}
    assert len(uids) == 200
