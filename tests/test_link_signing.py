"""protocol.link.signing: the inbound signing policy and the (shareable) replay record."""

from __future__ import annotations

import pytest

from protocol import mavlink as mav
from protocol.link import Encoder, ReplayRecord, SigningKeyError, SigningPolicy, Verdict
from protocol.mavlink import mavlink2 as ml

KEY = bytes(range(1, 33))
NOW = 1_700_000_000.0  # Unix s


def _msg(frame: bytes) -> ml.MAVLink_message:
    msgs = mav.make_codec(1, 1).parse_buffer(frame) or []
    assert len(msgs) == 1
    return msgs[0]


def _sender(key: bytes | None = KEY, sysid: int = 255, t: float = NOW) -> Encoder:
    return Encoder(mav.make_codec(sysid, 190, signing_key=key, initial_timestamp=mav.signing_timestamp(t)))


HB = ml.MAVLink_heartbeat_message(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
SET_MODE = ml.MAVLink_set_mode_message(1, 1, 12)


def _policy(**kw: object) -> SigningPolicy:
    return SigningPolicy(KEY, wall_clock=lambda: NOW, **kw)  # type: ignore[arg-type]


def test_unsigned_frames_protected_strict_and_not_required() -> None:
    plain = _sender(None)
    hb, cmd = _msg(plain.encode(HB)), _msg(plain.encode(SET_MODE))
    p = _policy()
    assert p.check(hb) is Verdict.UNSIGNED_ACCEPTED  # observers may watch
    assert p.check(cmd) is Verdict.UNSIGNED_REJECTED  # but not command
    assert _policy(strict=True).check(hb) is Verdict.UNSIGNED_REJECTED
    assert p.check(cmd, require=False) is Verdict.UNSIGNED_ACCEPTED  # SIGNING_REQUIRE = 0


def test_signed_frames_bad_signature_and_replay() -> None:
    p = _policy()
    s = _sender()
    first = s.encode(SET_MODE)
    assert p.check(_msg(first)) is Verdict.SIGNED_OK
    assert p.check(_msg(first), require=False) is Verdict.REPLAY  # whatever require says
    assert p.check(_msg(s.encode(SET_MODE))) is Verdict.SIGNED_OK  # the next timestamp
    forged = _sender(bytes(32 * [7]), sysid=254)
    assert p.check(_msg(forged.encode(SET_MODE)), require=False) is Verdict.BAD_SIGNATURE
    old = _sender(t=NOW - 61.0)  # a new stream more than a minute behind our clock
    assert p.check(_msg(old.encode(HB))) is Verdict.REPLAY
    assert p.check(_msg(_sender(sysid=200, t=NOW - 59.0).encode(HB))) is Verdict.SIGNED_OK


def test_a_forged_frame_does_not_advance_the_record() -> None:
    p = _policy()
    s = _sender()
    frame = bytearray(s.encode(SET_MODE))
    frame[-1] ^= 0xFF  # a far-future timestamp with a wrong signature must not lock the stream out
    frame[-12:-6] = (2**47).to_bytes(6, "little")
    assert p.check(_msg(bytes(frame))) is Verdict.BAD_SIGNATURE
    assert p.check(_msg(s.encode(SET_MODE))) is Verdict.SIGNED_OK


def test_each_policy_keeps_its_own_record_unless_one_is_shared() -> None:
    frame = _sender().encode(SET_MODE)
    a, b = _policy(), _policy()
    assert a.check(_msg(frame)) is Verdict.SIGNED_OK
    assert b.check(_msg(frame)) is Verdict.SIGNED_OK  # per-policy records (today's per-vehicle rule)
    shared = ReplayRecord()
    c, d = _policy(replay=shared), _policy(replay=shared)
    assert c.check(_msg(frame)) is Verdict.SIGNED_OK
    assert d.check(_msg(frame)) is Verdict.REPLAY  # one record for both
    assert len(shared) == 1 and shared.last((0, 255, 190)) is not None


def test_replay_record_rule() -> None:
    r = ReplayRecord()
    now = 10_000_000
    assert not r.accept((0, 1, 1), now - 6_000_001, now)  # new stream, > 1 min behind
    assert r.accept((0, 1, 1), now - 6_000_000, now)
    assert not r.accept((0, 1, 1), now - 6_000_000, now)  # not above the last one
    assert r.accept((0, 1, 1), now - 5_999_999, now)
    assert r.accept((1, 1, 1), now, now)  # another link id is another stream
    assert r.last((0, 1, 1)) == now - 5_999_999 and r.last((9, 9, 9)) is None


def test_policy_needs_a_32_byte_key() -> None:
    with pytest.raises(SigningKeyError, match="32 bytes"):
        SigningPolicy(b"short")


def test_rejected_verdicts_count_on_the_stats_that_name_them() -> None:
    from types import SimpleNamespace

    from protocol.link.signing import Verdict

    st = SimpleNamespace(rx_unsigned_rejected=0, rx_bad_signature=0, rx_replay=0)
    for v in (Verdict.UNSIGNED_REJECTED, Verdict.BAD_SIGNATURE, Verdict.REPLAY, Verdict.REPLAY,
              Verdict.SIGNED_OK, Verdict.UNSIGNED_ACCEPTED):
        v.count_rejection(st)
    assert (st.rx_unsigned_rejected, st.rx_bad_signature, st.rx_replay) == (1, 1, 2)
