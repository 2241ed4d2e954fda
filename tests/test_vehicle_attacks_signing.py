"""Regression tests of the signing attacks of issue 10 (D2, D5, D6): bounded, loopback (or socketless),
each failing on the code before its fix (see /work/wt/notes/harden.md)."""

from __future__ import annotations

import time
from typing import Any

import pytest

from protocol import mavlink as mav
from protocol.link import Encoder, ReplayRecord, SigningPolicy, Verdict
from protocol.link.signing import NEW_STREAM_MAX_LAG_TICKS, TICKS_PER_S
from protocol.mavlink import mavlink2 as ml
from tests.attack_helpers import GCS_ADDR, KEY, LOOPBACK, Wire, gcs_heartbeat
from tests.conftest import MavClient

pytestmark = pytest.mark.timeout(60)

GUIDED, RTL = int(mav.PlaneMode.GUIDED), int(mav.PlaneMode.RTL)


def _armed_guided(w: Wire) -> None:
    v = w.link.vehicle
    v.set_mode(GUIDED, 0.0)
    assert v.arm(True, 0.0, force=True)
    w.link.set_param_local(mav.FS_GCS_ENABL, 1, 0.0)
    w.link.set_param_local(mav.FS_LONG_TIMEOUT, 2.0, 0.0)
    w.link.set_param_local(mav.SIGNING_REQUIRE, 1, 0.0)  # as the fleet sets it when a key is given


# ------------------------------------------------------------------------------------- D2


def test_d2_unsigned_heartbeats_do_not_hold_off_the_gcs_failsafe() -> None:
    """Key set, not strict: the signed GCS goes silent, spoofed unsigned heartbeats (sysid 255)
    continue -- the failsafe still fires after FS_LONG_TIMEOUT."""
    w = Wire(key=KEY)
    _armed_guided(w)
    signed = w.encoder(key=KEY)
    w.send(w.frame(gcs_heartbeat(), signed), GCS_ADDR, 0.05)
    spoof = w.encoder()
    t = 0.05
    for k in range(1, 31):  # 6 s of 5 Hz unsigned heartbeats from another address
        w.send(w.frame(gcs_heartbeat(), spoof), (LOOPBACK, 30000), k * 0.2)
        t = w.run(t, k * 0.2)
    assert w.link.vehicle.mode == RTL, "spoofed unsigned heartbeats held the GCS failsafe off"


def test_d2_one_unsigned_heartbeat_does_not_arm_the_gcs_failsafe() -> None:
    w = Wire(key=KEY)
    _armed_guided(w)
    w.send(w.frame(gcs_heartbeat()), (LOOPBACK, 30000), 0.05)
    w.run(0.0, 5.0)
    assert w.link.vehicle.mode == GUIDED, "an unsigned heartbeat armed the GCS failsafe"
    w.send(w.frame(gcs_heartbeat(), w.encoder(key=KEY)), GCS_ADDR, 5.0)  # a signed one does
    w.run(5.0, 8.0)
    assert w.link.vehicle.mode == RTL


# ------------------------------------------------------------------------------------- D5


def test_d5_one_replay_record_across_the_fleet(fleet_factory: Any, client_factory: Any) -> None:
    """A signed target-0 request captured at vehicle 1 is a replay at vehicles 2 and 3 (strict)."""
    fleet = fleet_factory(signing_key=KEY, count=3, signing_strict=True)
    gcs: MavClient = client_factory(fleet.ports[0], signing_key=KEY)
    req = ml.MAVLink_command_long_message(0, 0, ml.MAV_CMD_REQUEST_MESSAGE, 0,
                                          ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    gcs.encoder.refresh_timestamp(time.time())
    captured = gcs.encoder.encode(req)
    t0 = time.monotonic()
    gcs.send_raw(captured)
    gcs.wait_for(lambda m: m.get_type() == "AUTOPILOT_VERSION" and m.get_srcSystem() == 1, since=t0)
    attacker = client_factory(fleet.ports[1])
    t1 = time.monotonic()
    for port in fleet.ports[1:]:
        attacker.send_raw(captured, (LOOPBACK, port))
    deadline = time.monotonic() + 3
    def replays() -> list[int]:
        return [int(lk.stats.rx_replay) for lk in fleet.fleet.links]

    while fleet.call(replays)[1:] != [1, 1]:
        assert not attacker.messages("AUTOPILOT_VERSION", since=t1), "replayed frame accepted"
        assert time.monotonic() < deadline, fleet.call(replays)
        time.sleep(0.02)
    assert not attacker.messages("AUTOPILOT_VERSION", since=t1)


def test_d5_replay_record_shared_by_policies_accepts_a_copy_once_per_endpoint() -> None:
    """One frame fanned out to several endpoints within the copy window is not a replay; the same
    frame later (or from another address) is."""
    record = ReplayRecord()
    now = 1.8e9
    p1, p2, p3 = (SigningPolicy(KEY, wall_clock=lambda: now, replay=record) for _ in range(3))
    enc = Encoder(mav.make_codec(255, 190, signing_key=KEY))
    enc.refresh_timestamp(now)
    frame = enc.encode(gcs_heartbeat())
    msg = mav.make_codec(1, 1).parse_buffer(frame)[0]
    assert p1.check(msg, source=GCS_ADDR) is Verdict.SIGNED_OK
    assert p2.check(msg, source=GCS_ADDR) is Verdict.SIGNED_OK  # the same frame at a second endpoint
    assert p2.check(msg, source=GCS_ADDR) is Verdict.REPLAY  # the second endpoint has it already
    assert p3.check(msg, source=(LOOPBACK, 30000)) is Verdict.REPLAY  # captured and resent elsewhere


# ------------------------------------------------------------------------------------- D6


def test_d6_future_timestamp_is_rejected_and_does_not_lock_the_stream() -> None:
    now = 1.8e9
    policy = SigningPolicy(KEY, wall_clock=lambda: now)
    parser = mav.make_codec(1, 1)
    ahead = Encoder(mav.make_codec(255, 190, signing_key=KEY))
    ahead.refresh_timestamp(now + 365 * 86400)
    future = parser.parse_buffer(ahead.encode(gcs_heartbeat()))[0]
    assert policy.check(future) is Verdict.REPLAY
    gcs = Encoder(mav.make_codec(255, 190, signing_key=KEY))
    gcs.refresh_timestamp(now)
    verdicts = [policy.check(parser.parse_buffer(gcs.encode(gcs_heartbeat()))[0]) for _ in range(20)]
    assert verdicts == [Verdict.SIGNED_OK] * 20
    # within the margin (59 s ahead of our clock) is still fresh
    near = Encoder(mav.make_codec(254, 190, signing_key=KEY))
    near.refresh_timestamp(now + 59)
    assert policy.check(parser.parse_buffer(near.encode(gcs_heartbeat()))[0]) is Verdict.SIGNED_OK
    assert NEW_STREAM_MAX_LAG_TICKS == 60 * TICKS_PER_S
