"""Loopback tests of the simulated fleet's MAVLink endpoint with a real client on the wire:
garbage, signing, mavutil, handler errors and merged-port routing.

The fleet runs in-process (its own thread and event loop), or as a subprocess where timing
matters, on ephemeral 127.0.0.1 ports; the client is a plain UDP socket plus pymavlink's codec.
Every wait has a timeout.
"""

from __future__ import annotations

import logging
import os
import random
import time
from typing import Any

import pytest

from protocol import mavlink as mav
from protocol.mavlink import mavlink2 as ml
from tests.conftest import LOOPBACK, MavClient, ack_for
from tests.vehicle_endpoint_support import (
    GUIDED,
    LOITER,
    MANUAL,
    RTL,
    hb_from,
)

pytestmark = pytest.mark.timeout(60)


def test_random_datagrams_do_not_stop_telemetry(fleet_factory: Any, client_factory: Any) -> None:
    fleet = fleet_factory()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.wait_for("LOCAL_POSITION_NED", timeout=3)
    rng = random.Random(20240501)
    codec = mav.make_codec(255, 190)
    v1 = crc = 0
    datagrams: list[bytes] = []
    for i in range(10_000):
        kind = i % 10
        if kind == 0:  # MAVLink 1 frame (valid)
            datagrams.append(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(codec, force_mavlink1=True))
            v1 += 1
        elif kind == 1:  # MAVLink 2 frame with a broken CRC
            buf = bytearray(ml.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0).pack(codec))
            buf[-1] ^= 0xFF
            datagrams.append(bytes(buf))
            crc += 1
        elif kind == 2:  # a 0xFD start then noise
            datagrams.append(bytes([0xFD]) + rng.randbytes(rng.randint(0, 280)))
        else:
            datagrams.append(rng.randbytes(rng.randint(1, 300)))
    link = fleet.fleet.link(1)
    base = link.stats.rx_datagrams
    base_invalid = link.stats.rx_invalid_datagrams
    t0 = time.monotonic()
    burst = 100
    flood_s = 1.0  # paced to last at least this long: the telemetry check below always has a window
    for k in range(0, len(datagrams), burst):
        for d in datagrams[k:k + burst]:
            c.send_raw(d)
        deadline = time.monotonic() + 1.0
        # bounded in flight: wait until processed (the kernel may drop a few under load: move on)
        while link.stats.rx_datagrams - base < k + burst and time.monotonic() < deadline:
            time.sleep(0.002)
        time.sleep(max(0.0, t0 + flood_s * (k + burst) / len(datagrams) - time.monotonic()))
        assert time.monotonic() - t0 < 30
    t1 = time.monotonic()
    deadline = t1 + 1.0  # the last burst's datagrams: processed, or dropped by the kernel
    while link.stats.rx_datagrams - base < len(datagrams) and time.monotonic() < deadline:
        time.sleep(0.005)
    st = link.stats
    received = st.rx_datagrams - base
    print(f"fuzz: 10000 datagrams sent in {t1 - t0:.2f} s, {received} received; "
          f"invalid={st.rx_invalid_datagrams - base_invalid} v1={st.rx_mavlink1} crc={st.rx_bad_crc} "
          f"junk={st.rx_bad_data} trunc={st.rx_truncated} overflow={st.rx_dropped_overflow}")
    assert received >= 9_900
    # every datagram that arrived was counted as invalid (or as a queue overflow), none got through
    assert st.rx_invalid_datagrams - base_invalid + st.rx_dropped_overflow == received
    assert st.rx_mavlink1 >= v1 * received / 10_000 - 20 and st.rx_bad_crc >= crc * received / 10_000 - 20
    c.heartbeat()
    c.wait_for("LOCAL_POSITION_NED", timeout=1)
    assert st.handler_errors == 0 and st.step_errors == 0
    assert fleet.fleet.vehicles[0].mode == GUIDED and fleet.fleet.vehicles[0].armed  # nothing got through
    during = [t for t, _ in c.messages("LOCAL_POSITION_NED", since=t0) if t <= t1]
    assert t1 - t0 >= flood_s
    print(f"fuzz: LOCAL_POSITION_NED during the flood {len(during) / (t1 - t0):.1f} Hz (50 Hz stream)")
    assert len(during) / (t1 - t0) > 40.0  # telemetry kept flowing during the flood (80 % of 50 Hz)


def test_signing_rejects_unsigned_and_accepts_signed(fleet_factory: Any, client_factory: Any) -> None:
    key = os.urandom(32)
    fleet = fleet_factory(signing_key=key)
    port = fleet.ports[0]
    signed = client_factory(port, signing_key=key)
    unsigned = client_factory(port)
    forged = client_factory(port, sysid=254, signing_key=os.urandom(32))
    link = fleet.fleet.link(1)
    # telemetry is signed with the fleet key
    signed.heartbeat()
    _, hb = signed.wait_for(hb_from(1), timeout=3)
    buf = bytes(hb.get_msgbuf())
    assert buf[2] & ml.MAVLINK_IFLAG_SIGNED
    from protocol.link.signing import SigningPolicy, Verdict
    assert SigningPolicy(key).check(hb) is Verdict.SIGNED_OK

    def sp(c: MavClient) -> None:
        c.send(ml.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, ml.MAV_FRAME_LOCAL_NED, mav.TYPE_MASK_POS_VEL, 100, 0, -100, 31.4, 0, 0, 0, 0, 0, 0, 0))

    for _ in range(5):
        sp(unsigned)
        sp(forged)
    unsigned.command_long(1, ml.MAV_CMD_DO_SET_MODE, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL)
    unsigned.set_param(1, "SIM_LINK_CUT", 1)
    unsigned.heartbeat()  # unsigned read-only traffic is still allowed: observers can watch
    t0 = time.monotonic()
    unsigned.send(ml.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", -1))
    unsigned.wait_for(lambda m: m.get_type() == "PARAM_VALUE", timeout=2, since=t0)
    assert not unsigned.messages("COMMAND_ACK")
    st = link.stats
    assert st.rx_unsigned_rejected == 7 and st.rx_bad_signature == 5
    assert st.setpoints_accepted == 0
    assert fleet.fleet.vehicles[0].mode == GUIDED and not fleet.fleet.vehicles[0].link_cut
    for _ in range(3):
        sp(signed)
    ack = signed.request(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_DO_SET_MODE, 0,
                                                         ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER,
                                                         0, 0, 0, 0, 0), ack_for(ml.MAV_CMD_DO_SET_MODE))
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    assert link.stats.setpoints_accepted == 3
    # a replayed signed frame is refused
    frame = ml.MAVLink_set_mode_message(1, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL).pack(signed.tx)
    signed.send_raw(frame)
    signed.send_raw(frame)
    deadline = time.monotonic() + 2
    while link.stats.rx_replay < 1:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    print(f"signing: unsigned rejected {st.rx_unsigned_rejected}, bad signature {st.rx_bad_signature}, "
          f"replay {link.stats.rx_replay}, signed setpoints accepted {link.stats.setpoints_accepted}")


def test_mavutil_client_sees_a_guided_fixed_wing(fleet_factory: Any) -> None:
    from pymavlink import mavutil

    fleet = fleet_factory(count=2)
    port = fleet.ports[1]
    conn = mavutil.mavlink_connection(f"udpout:{LOOPBACK}:{port}", source_system=255, source_component=190)
    try:
        deadline = time.monotonic() + 10
        hb = None
        while hb is None and time.monotonic() < deadline:
            conn.mav.heartbeat_send(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        assert hb is not None, "mavutil saw no heartbeat"
        assert hb.get_srcSystem() == 2 and hb.type == ml.MAV_TYPE_FIXED_WING
        assert conn.flightmode == "GUIDED"
        assert conn.mavlink20()
        conn.param_fetch_one("GUID_TIMEOUT")
        pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        assert pv is not None and pv.param_id == "GUID_TIMEOUT" and pv.param_value == pytest.approx(3.0)
        conn.set_mode("LOITER")
        deadline = time.monotonic() + 5
        while conn.flightmode != "LOITER":
            assert time.monotonic() < deadline, conn.flightmode
            conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
    finally:
        conn.close()


def test_handler_exception_and_unknown_types_survive(fleet_factory: Any, client_factory: Any,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    fleet = fleet_factory()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.wait_for("LOCAL_POSITION_NED", timeout=3)
    vehicle = fleet.fleet.vehicles[0]

    def boom(*_a: Any) -> bool:
        raise RuntimeError("injected handler failure")

    fleet.expect_errors(1, 3)  # the teardown check: exactly the three injected failures
    caplog.set_level(logging.INFO, logger="vehicle_sim")
    fleet.call(lambda: setattr(vehicle, "on_setpoint", boom))
    for _ in range(3):
        c.send(ml.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, ml.MAV_FRAME_LOCAL_NED, mav.TYPE_MASK_POS_VEL, 0, 0, -100, 31, 0, 0, 0, 0, 0, 0, 0))
        c.send(ml.MAVLink_gps_input_message(0, 0, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 10))
    t0 = time.monotonic()
    c.wait_for("LOCAL_POSITION_NED", timeout=1, since=t0 + 0.1)
    st = fleet.fleet.link(1).stats
    assert st.handler_errors == 3 and st.rx_unhandled == 3
    # the unhandled type is logged once per vehicle, not once per message
    assert sum("GPS_INPUT" in r.getMessage() for r in caplog.records) == 1, caplog.records


# ------------------------------------------------------------------- routing (merged port)


@pytest.fixture
def merged_gcs() -> Any:
    """A GCS on the fleet's merged port: bound first, its port becomes the fleet's ``out``."""
    c = MavClient(0)
    yield c
    c.close()


def _hb_mode(c: MavClient, sysid: int, since: float) -> int:
    return int(c.wait_for(hb_from(sysid), timeout=3, since=since)[1].custom_mode)


def test_merged_port_routes_targeted_messages_to_their_vehicle(fleet_factory: Any, merged_gcs: Any) -> None:
    gcs = merged_gcs
    fleet = fleet_factory(count=3, outs=[f"{LOOPBACK}:{gcs.port}"])
    ports = fleet.ports
    for sid in (1, 2, 3):
        gcs.wait_for(hb_from(sid), timeout=3)
    v1 = (LOOPBACK, ports[0])
    # SET_MODE for vehicle 2 sent to vehicle 1's socket (the one a udpin GCS heard last)
    t0 = time.monotonic()
    gcs.send(ml.MAVLink_set_mode_message(2, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER), v1)
    _, ack = gcs.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == ml.MAVLINK_MSG_ID_SET_MODE,
                          timeout=3, since=t0)
    assert ack.get_srcSystem() == 2 and ack.result == ml.MAV_RESULT_ACCEPTED
    assert ack.src_addr == (LOOPBACK, ports[1])  # the reply leaves from the target vehicle's socket
    assert (ack.target_system, ack.target_component) == (255, 190)
    t1 = time.monotonic()
    assert _hb_mode(gcs, 2, t1) == LOITER and _hb_mode(gcs, 1, t1) == GUIDED
    # COMMAND_LONG DO_SET_MODE for vehicle 3, again on vehicle 1's socket
    t0 = time.monotonic()
    gcs.send(ml.MAVLink_command_long_message(3, 1, ml.MAV_CMD_DO_SET_MODE, 0,
                                             ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, RTL, 0, 0, 0, 0, 0), v1)
    _, ack = gcs.wait_for(ack_for(ml.MAV_CMD_DO_SET_MODE), timeout=3, since=t0)
    assert ack.get_srcSystem() == 3 and ack.src_addr == (LOOPBACK, ports[2])
    assert _hb_mode(gcs, 3, time.monotonic()) == RTL
    # a target that is not in the fleet stays "wrong target" on the receiving vehicle
    gcs.send(ml.MAVLink_set_mode_message(9, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER), v1)
    stats = fleet.call(fleet.fleet.collect_stats)
    deadline = time.monotonic() + 2
    while stats.vehicles[1].rx_wrong_target < 1:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    s1, s2, s3 = (stats.vehicles[i] for i in (1, 2, 3))
    assert s1.rx_routed_out == 2 and s2.rx_routed_in == 1 and s3.rx_routed_in == 1
    assert stats.routed_messages == 2 and s1.rx_wrong_target == 1
    # the merged-port GCS is an ``out`` of every vehicle already: no second channel, no doubled stream
    for sid in (2, 3):
        chans = fleet.call(lambda s=sid: [(c.addr, c.is_out) for c in fleet.fleet.link(s).channels.values()])
        assert chans == [((LOOPBACK, gcs.port), True)]


def test_merged_port_gcs_heartbeats_feed_every_vehicles_failsafe(fleet_factory: Any, merged_gcs: Any) -> None:
    gcs = merged_gcs
    fleet = fleet_factory(count=3, outs=[f"{LOOPBACK}:{gcs.port}"],
                          params={"FS_GCS_ENABL": 1, "FS_LONG_TIMEOUT": 1.0, "FS_LONG_ACTN": 1})
    v1 = (LOOPBACK, fleet.ports[0])
    t_start = time.monotonic()
    t_last = t_start
    while time.monotonic() - t_start < 2.5:  # 2.5 x FS_LONG_TIMEOUT, every heartbeat on vehicle 1's socket
        gcs.send(ml.MAVLink_heartbeat_message(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), v1)
        t_last = time.monotonic()
        time.sleep(0.1)
    hbs = gcs.messages("HEARTBEAT", since=t_start)
    for sid in (1, 2, 3):
        modes = {m.custom_mode for _, m in hbs if m.get_srcSystem() == sid}
        assert modes == {GUIDED}, (sid, modes)  # nobody's FS_GCS fired while heartbeats flowed
    assert not [m for _, m in gcs.messages("STATUSTEXT") if "Failsafe" in m.text]
    # ... and every vehicle had heard the GCS: silence now puts each of them into RTL
    for sid in (1, 2, 3):
        t_rtl, _ = gcs.wait_for(hb_from(sid, RTL), timeout=4, since=t_last)
        assert t_rtl - t_last > 0.9
    stats = fleet.call(fleet.fleet.collect_stats)
    assert stats.vehicles[2].rx_routed_in >= 20 and stats.vehicles[3].rx_routed_in >= 20
    assert stats.vehicles[1].rx_routed_out == stats.vehicles[2].rx_routed_in + stats.vehicles[3].rx_routed_in


def test_routing_applies_the_target_vehicles_link_cut_and_signing(fleet_factory: Any,
                                                                  merged_gcs: Any) -> None:
    key = os.urandom(32)
    gcs = merged_gcs
    fleet = fleet_factory(count=3, outs=[f"{LOOPBACK}:{gcs.port}"], signing_key=key)
    v1 = (LOOPBACK, fleet.ports[0])
    gcs.wait_for(hb_from(2), timeout=3)
    # unsigned SET_MODE for vehicle 2 through vehicle 1's socket: vehicle 2's signing policy refuses it
    gcs.send(ml.MAVLink_set_mode_message(2, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER), v1)
    signer = mav.make_codec(255, 190, signing_key=key)
    frame = ml.MAVLink_set_mode_message(3, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER).pack(signer)
    fleet.call(lambda: fleet.fleet.link(3).set_param_local(mav.SIM_LINK_CUT, 1.0, fleet.fleet.now()))
    gcs.send_raw(frame, v1)  # signed, but vehicle 3's link is cut
    deadline = time.monotonic() + 2
    while True:
        st = fleet.call(fleet.fleet.collect_stats)
        if st.vehicles[2].rx_unsigned_rejected and st.vehicles[3].rx_dropped_link_cut:
            break
        assert time.monotonic() < deadline, st.summary()
        time.sleep(0.02)
    assert [v.mode for v in fleet.fleet.vehicles] == [GUIDED, GUIDED, GUIDED]
    assert st.vehicles[1].rx_unsigned_rejected == 0  # not vehicle 1's business
    t0 = time.monotonic()
    signed = ml.MAVLink_set_mode_message(2, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER).pack(signer)
    gcs.send_raw(signed, v1)
    _, ack = gcs.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == 2,
                          timeout=3, since=t0)
    assert ack.result == ml.MAV_RESULT_ACCEPTED


def test_broadcasts_from_a_per_vehicle_client_are_not_fanned_out(fleet_factory: Any, client_factory: Any,
                                                                 merged_gcs: Any) -> None:
    fleet = fleet_factory(count=2, outs=[f"{LOOPBACK}:{merged_gcs.port}"])
    c = client_factory(fleet.ports[0])  # a tool on vehicle 1's own port
    c.heartbeat()
    c.wait_for(hb_from(1), timeout=3)
    # targeted at vehicle 2 from that client: routed (the client asked for vehicle 2 by sysid)
    cmd = ml.MAVLink_command_long_message(2, 1, ml.MAV_CMD_DO_SET_MODE, 0,
                                          ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER, 0, 0, 0, 0, 0)
    ack = c.request(cmd, lambda m: m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == 2)
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    st = fleet.call(fleet.fleet.collect_stats)
    assert st.vehicles[2].rx_routed_in == 1  # the HEARTBEAT stayed with vehicle 1
    assert len(fleet.call(lambda: list(fleet.fleet.link(1).channels))) == 2  # merged out + the client


def test_mavutil_udpin_on_the_merged_port_commands_vehicle_2(fleet_factory: Any) -> None:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:0", source_system=255, source_component=190)
    try:
        merged = conn.port.getsockname()[1]
        fleet = fleet_factory(count=2, outs=[f"{LOOPBACK}:{merged}"])
        v1 = (LOOPBACK, fleet.ports[0])
        deadline = time.monotonic() + 10
        seen: set[int] = set()
        while seen != {1, 2} or not conn.mavlink20():
            assert time.monotonic() < deadline, seen
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if hb is not None:
                seen.add(hb.get_srcSystem())

        def from_v1_socket() -> None:  # as if the last packet had come from vehicle 1's socket
            conn.last_address = v1

        def wait_ack(command: int) -> Any:
            end = time.monotonic() + 5
            while time.monotonic() < end:
                m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                if m is not None and m.get_srcSystem() == 2 and m.command == command:
                    return m
            raise AssertionError(f"no COMMAND_ACK {command} from vehicle 2")

        def wait_mode(mode: int) -> None:
            end = time.monotonic() + 5
            while time.monotonic() < end:
                m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
                if m is not None and m.get_srcSystem() == 2 and m.custom_mode == mode:
                    return
            raise AssertionError(f"vehicle 2 never reported mode {mode}")

        from_v1_socket()
        conn.mav.set_mode_send(2, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER)
        assert wait_ack(ml.MAVLINK_MSG_ID_SET_MODE).result == ml.MAV_RESULT_ACCEPTED
        wait_mode(LOITER)
        from_v1_socket()
        conn.mav.command_long_send(2, 1, ml.MAV_CMD_DO_SET_MODE, 0, ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                   RTL, 0, 0, 0, 0, 0)
        assert wait_ack(ml.MAV_CMD_DO_SET_MODE).result == ml.MAV_RESULT_ACCEPTED
        wait_mode(RTL)
        assert fleet.fleet.vehicles[0].mode == GUIDED  # vehicle 1 only passed the messages on
        assert fleet.call(fleet.fleet.collect_stats).vehicles[2].rx_routed_in >= 2
    finally:
        conn.close()
