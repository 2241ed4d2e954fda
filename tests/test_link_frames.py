"""protocol.link.frames and protocol.link.encoder: datagram parsing with counters, frame encoding."""

from __future__ import annotations

import dataclasses

import pytest

from protocol import mavlink as mav
from protocol.link import DatagramParser, Encoder, FrameCounters, FrameCountersSnapshot, split_frames
from protocol.mavlink import mavlink2 as ml

KEY = bytes(range(1, 33))


def _hb() -> ml.MAVLink_heartbeat_message:
    return ml.MAVLink_heartbeat_message(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def _parser(count_accepted: bool = True) -> DatagramParser:
    return DatagramParser(mav.make_codec(1, 1), count_accepted=count_accepted)


def test_well_formed_frames_of_one_datagram_are_returned_in_order() -> None:
    enc = Encoder(mav.make_codec(255, 190))
    data = enc.encode(_hb()) + enc.encode(ml.MAVLink_param_request_list_message(1, 1))
    p = _parser()
    msgs = p.parse(data)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "PARAM_REQUEST_LIST"]
    assert [m.get_seq() for m in msgs] == [0, 1]
    c = p.counters
    assert (c.rx_datagrams, c.rx_bytes, c.rx_messages, c.rx_invalid_datagrams) == (1, len(data), 2, 0)
    assert not p.saw_mavlink1


def test_every_rejection_is_counted() -> None:
    enc = Encoder(mav.make_codec(255, 190))
    p = _parser()
    good = enc.encode(_hb())
    bad_crc = bytearray(enc.encode(_hb()))
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(enc.encode(_hb()))
    unknown[7:10] = (9999).to_bytes(3, "little")  # a message id the dialect does not know
    v1 = _hb().pack(mav.make_codec(200, 1), force_mavlink1=True)
    cases = [
        (bytes(bad_crc), "rx_bad_crc"),
        (b"\x00garbage", "rx_bad_data"),
        (good[:-4], "rx_truncated"),
        (bytes(unknown), "rx_unknown_msgid"),
        (v1, "rx_mavlink1"),
    ]
    for data, counter in cases:
        before = dataclasses.asdict(p.counters)
        assert p.parse(data) == [], counter
        after = dataclasses.asdict(p.counters)
        assert after[counter] == before[counter] + 1, counter
        assert after["rx_invalid_datagrams"] == before["rx_invalid_datagrams"] + 1
        assert after["rx_messages"] == before["rx_messages"]
    assert p.counters.rx_datagrams == len(cases)


def test_a_valid_mavlink1_frame_is_reported_and_a_truncated_tail_never_spans_datagrams() -> None:
    enc = Encoder(mav.make_codec(255, 190))
    p = _parser()
    v1 = _hb().pack(mav.make_codec(200, 1), force_mavlink1=True)
    assert p.parse(v1 + enc.encode(_hb())) and p.saw_mavlink1
    assert p.parse(enc.encode(_hb())) and not p.saw_mavlink1  # per datagram
    frame = enc.encode(_hb())
    # the two halves of one frame in two datagrams: neither is a message (the parser was reset)
    assert p.parse(frame[:8]) == [] and p.parse(frame[8:]) == []
    assert p.counters.rx_truncated == 1
    assert [m.get_type() for m in p.parse(frame)] == ["HEARTBEAT"]  # and the parser still works


def test_count_accepted_false_leaves_messages_to_the_caller() -> None:
    p = _parser(count_accepted=False)
    assert p.parse(Encoder(mav.make_codec(255, 190)).encode(_hb()))
    assert p.parse(b"junk") == []
    c = p.counters
    assert (c.rx_datagrams, c.rx_messages, c.rx_invalid_datagrams, c.rx_bad_data) == (2, 0, 0, 1)


def test_signed_frames_parse_whatever_the_key() -> None:
    enc = Encoder(mav.make_codec(255, 190, signing_key=KEY))
    msgs = _parser().parse(enc.encode(_hb()))
    assert len(msgs) == 1 and msgs[0].get_msgbuf()[2] & ml.MAVLINK_IFLAG_SIGNED


def test_counter_snapshot_is_frozen_and_has_every_field() -> None:
    assert [f.name for f in dataclasses.fields(FrameCountersSnapshot)] == \
        [f.name for f in dataclasses.fields(FrameCounters)]
    c = FrameCounters(rx_datagrams=3, rx_bad_crc=1)
    snap = c.snapshot()
    c.rx_datagrams += 1
    assert (snap.rx_datagrams, snap.rx_bad_crc) == (3, 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.rx_datagrams = 0  # type: ignore[misc]


@pytest.mark.parametrize("key", [None, KEY])
def test_encoder_frame_fast_path_equals_encode_and_advances_seq(key: bytes | None) -> None:
    a = Encoder(mav.make_codec(3, signing_key=key, initial_timestamp=1000))
    b = Encoder(mav.make_codec(3, signing_key=key, initial_timestamp=1000))
    fe = mav.FrameEncoder(ml.MAVLink_attitude_message)
    for i in range(300):  # across the 255 -> 0 wrap
        fields = (i, 0.1, 0.2, -0.3, 0.0, 0.0, 0.01 * i)
        assert a.encode(ml.MAVLink_attitude_message(*fields)) == b.frame(fe, *fields)
    assert a.seq == b.seq == 300 % 256


def test_encoder_refresh_timestamp_only_moves_a_signing_clock_forward() -> None:
    enc = Encoder(mav.make_codec(3, signing_key=KEY, initial_timestamp=5))
    enc.refresh_timestamp(1420070400.0 + 10.0)  # 10 s after the signing epoch
    assert enc.codec.signing.timestamp == 10 * 100_000
    enc.refresh_timestamp(1420070400.0 + 1.0)  # never backwards
    assert enc.codec.signing.timestamp == 10 * 100_000
    plain = Encoder(mav.make_codec(3))
    plain.refresh_timestamp(1e9)
    assert not plain.signing and plain.codec.signing.timestamp == 0


def test_split_frames_by_header() -> None:
    enc = Encoder(mav.make_codec(255, 190, signing_key=KEY))
    f1, f2 = enc.encode(_hb()), enc.encode(ml.MAVLink_param_request_list_message(1, 1))
    v1 = _hb().pack(mav.make_codec(200, 1), force_mavlink1=True)
    assert split_frames(b"\x00\x01" + f1 + v1 + f2 + f1[:5]) == [f1, v1, f2]
    assert split_frames(b"") == [] and split_frames(b"\xfd") == []


def test_an_exception_inside_pymavlink_counts_as_bad_data() -> None:
    p = _parser()

    def boom(data: bytes) -> None:
        raise IndexError("hostile input")

    p.codec.parse_buffer = boom
    assert p.parse(b"\xfd\x01") == []
    assert (p.counters.rx_bad_data, p.counters.rx_invalid_datagrams) == (1, 1)
