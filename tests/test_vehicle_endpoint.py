"""Loopback tests of the simulated fleet's MAVLink endpoint with a real client on the wire:
frames, identity, streams, parameters and commands.

The fleet runs in-process (its own thread and event loop), or as a subprocess where timing
matters, on ephemeral 127.0.0.1 ports; the client is a plain UDP socket plus pymavlink's codec.
Every wait has a timeout.
"""

from __future__ import annotations

import itertools
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

import pytest

from protocol import mavlink as mav
from protocol.link import DeadlineScheduler
from protocol.mavlink import mavlink2 as ml
from tests.conftest import LOOPBACK, FleetProcess, ack_for
from tests.vehicle_endpoint_support import (
    GUIDED,
    LOITER,
    MANUAL,
    hb_from,
    rate_of,
)
from vehicle_sim.endpoint.link import VehicleLink
from vehicle_sim.endpoint.streams import vehicle_uid
from vehicle_sim.fault_schedule import FaultSchedule

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("key", [None, bytes(range(1, 33))])
def test_frame_encoder_is_byte_identical_to_pymavlink_pack(key: bytes | None) -> None:
    cases: list[tuple[Any, tuple[Any, ...]]] = [
        (ml.MAVLink_local_position_ned_message, (5, 1.5, -2.0, 0.0, 0.0, 0.0, 0.0)),
        (ml.MAVLink_local_position_ned_message, (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),  # all-zero payload
        (ml.MAVLink_vfr_hud_message, (31.4, 31.4, 270, 22, 684.0, 0.0)),  # wire order != field order
        (ml.MAVLink_heartbeat_message, (1, 3, 217, 15, 4, 3)),
        (ml.MAVLink_attitude_message, (1000, 0.1, 0.0, -1.0, 0.0, 0.0, 0.02)),
        (ml.MAVLink_global_position_int_message, (77, -353632610, 1491652300, 684000, 100000, 3141, -5, 0,
                                                  9000)),
        (ml.MAVLink_sys_status_message, (1, 2, 3, 500, 12600, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0, 0)),
    ]
    a = mav.make_codec(3, signing_key=key, link_id=7, initial_timestamp=123456)
    b = mav.make_codec(3, signing_key=key, link_id=7, initial_timestamp=123456)
    for seq, (cls, fields) in enumerate(cases):
        a.seq = b.seq = (250 + seq) % 256
        assert mav.FrameEncoder(cls).pack(b, *fields) == cls(*fields).pack(a), cls.msgname
        assert b.signing.timestamp == a.signing.timestamp
    with pytest.raises(ValueError, match="array"):
        mav.FrameEncoder(ml.MAVLink_statustext_message)


def _mids(datagram: bytes) -> list[int]:
    return [m.get_msgId() for m in mav.make_codec(255, 190).parse_buffer(datagram) or []]


@pytest.mark.parametrize("coalesce", [True, False])
def test_stream_frames_coalesced_per_step_and_phased_per_vehicle(coalesce: bool) -> None:
    from vehicle_sim.model.vehicle import SimVehicle

    rates = {ml.MAVLINK_MSG_ID_HEARTBEAT: 1.0, ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
             ml.MAVLINK_MSG_ID_ATTITUDE: 50.0, ml.MAVLINK_MSG_ID_VFR_HUD: 50.0}
    sent: dict[int, list[tuple[int, bytes]]] = {1: [], 2: []}
    step = [0]  # the step being ticked, recorded with each datagram

    def sender(sid: int) -> Callable[[bytes, tuple[str, int]], None]:
        return lambda b, a: sent[sid].append((step[0], b))

    links = [VehicleLink(SimVehicle(sid), home=mav.DEFAULT_HOME, stream_rates_hz=rates, coalesce=coalesce,
                         send=sender(sid), outs=[(LOOPBACK, 9)])
             for sid in (1, 2)]
    for k in range(1, 101):  # one second at 100 Hz
        step[0] = k
        for link in links:
            link.tick(k * 0.01)
    for sid, link in zip((1, 2), links, strict=True):
        frames = [(k, mid) for k, d in sent[sid] for mid in _mids(d)]
        # HEARTBEAT at once, then at 1 Hz on the vehicle's phase (vehicle 2: one step earlier)
        hb_steps = [k for k, mid in frames if mid == ml.MAVLINK_MSG_ID_HEARTBEAT]
        assert hb_steps == ([1] if sid == 1 else [1, 100])
        pos_steps = [k for k, mid in frames if mid == ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
        assert len(pos_steps) == 50 and {k % 2 for k in pos_steps} == {(sid - 1) % 2 ^ 1}  # own phase
        assert link.stats.tx_messages == len(frames) == 150 + len(hb_steps)
        if coalesce:  # the three 50 Hz frames of a step share one datagram
            assert len(sent[sid]) == len({k for k, _ in frames})  # one datagram per step
            assert all(len(_mids(d)) >= 3 for k, d in sent[sid] if k in pos_steps)
        else:
            assert all(len(_mids(d)) == 1 for _, d in sent[sid])


def test_deadline_scheduler_counts_late_steps_without_drift() -> None:
    now = [100.0]
    s = DeadlineScheduler(0.01, clock=lambda: now[0])
    assert s.delay() == pytest.approx(0.01)
    for _ in range(10):  # on time: woken exactly at each deadline
        now[0] = s.next_deadline
        s.step_done()
    assert (s.steps, s.late) == (10, 0)
    assert s.next_deadline == pytest.approx(100.0 + 11 * 0.01)  # no drift: deadlines on the grid
    now[0] = s.next_deadline + 0.015  # one step overran by 1.5 periods
    s.step_done()
    assert s.late == 1 and s.skipped == 0
    now[0] += 1.0  # a long stall: skip ahead instead of bursting
    s.step_done()
    assert s.skipped > 90 and s.delay() > -0.011


def test_fault_schedule_injects_and_restores() -> None:
    from vehicle_sim.config import FaultInjection

    faults = [FaultInjection(at_s=1.0, sysid=2, param="SIM_LINK_CUT", value=1, restore_at_s=2.0),
              FaultInjection.model_validate({"at_s": 1.5, "sysid": 0, "param": "sim_flt_mu_p", "value": 0.5})]
    fs = FaultSchedule(faults, [1, 2, 3])
    assert fs.due(0.5) == []
    first = fs.due(1.0)
    assert [(s, n, v) for s, n, v, _ in first] == [(2, "SIM_LINK_CUT", 1.0)]
    fs.remember(first[0][3], 2, 0.0)
    assert [(s, n) for s, n, _, _ in fs.due(1.5)] == [(1, "SIM_FLT_MU_P"), (2, "SIM_FLT_MU_P"),
                                                      (3, "SIM_FLT_MU_P")]
    assert [(s, n, v, lbl) for s, n, v, lbl in fs.due(2.0)] == [(2, "SIM_LINK_CUT", 0.0, "restore")]
    assert len(fs) == 0


def test_uids_are_unique_per_vehicle_and_fleet() -> None:
    uids = {vehicle_uid(f, s)[0] for f in ("a", "b") for s in range(1, 101)}
    assert len(uids) == 200


def test_link_logic_without_sockets() -> None:
    """VehicleLink is I/O-free: frames out through the injected send()."""
    from vehicle_sim.model.vehicle import SimVehicle

    sent: list[tuple[bytes, tuple[str, int]]] = []
    link = VehicleLink(SimVehicle(7), home=mav.DEFAULT_HOME,
                       stream_rates_hz={ml.MAVLINK_MSG_ID_HEARTBEAT: 1.0},
                       send=lambda b, a: sent.append((b, a)), outs=[(LOOPBACK, 9)])
    link.tick(0.01)
    gcs = mav.make_codec(255, 190)
    msgs = gcs.parse_buffer(sent[0][0]) or []
    assert msgs[0].get_type() == "HEARTBEAT" and msgs[0].get_srcSystem() == 7
    assert sent[0][1] == (LOOPBACK, 9)
    link.handle_datagram(b"\x00garbage", (LOOPBACK, 1234), 0.02)
    assert link.stats.rx_invalid_datagrams == 1


# ---------------------------------------------------------------------- over the wire


def test_fleet_identity_heartbeat_and_stream_rates(fleet_process_factory: Any, client_factory: Any) -> None:
    merged = client_factory(0)  # the merged "GCS tool" port: every vehicle streams to it
    # a subprocess: the measured rates are the fleet's, not the test interpreter's scheduling
    fp: FleetProcess = fleet_process_factory("--count", "3", "--base-port", "0", "--out",
                                             f"{LOOPBACK}:{merged.port}", "--duration", "55")
    assert sorted(fp.ports) == [1, 2, 3]
    clients = {}
    for sysid, port in sorted(fp.ports.items()):
        c = client_factory(port)
        c.heartbeat()
        clients[sysid] = c
    # every vehicle seen on its own port with its own sysid, fixed-wing ArduPilot heartbeat
    uids = set()
    for sysid, c in clients.items():
        _, hb = c.wait_for(hb_from(sysid), timeout=3)
        assert hb.type == ml.MAV_TYPE_FIXED_WING
        assert hb.autopilot == ml.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.custom_mode == GUIDED
        assert hb.base_mode & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.base_mode & ml.MAV_MODE_FLAG_GUIDED_ENABLED
        assert hb.system_status == ml.MAV_STATE_ACTIVE
        assert {m.get_srcSystem() for _, m in c.messages()} == {sysid}
        av = c.request(ml.MAVLink_command_long_message(sysid, 1, ml.MAV_CMD_REQUEST_MESSAGE, 0,
                                                       ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0),
                       "AUTOPILOT_VERSION")
        assert av.capabilities & ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & ml.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        assert av.capabilities & ml.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        uids.add(av.uid)
    assert len(uids) == 3
    # the merged port hears all three
    deadline = time.monotonic() + 3
    while {m.get_srcSystem() for _, m in merged.messages("HEARTBEAT")} != {1, 2, 3}:
        assert time.monotonic() < deadline, "merged port did not hear every vehicle"
        time.sleep(0.05)

    # rates, measured over 3 s on vehicle 2's peer link
    c = clients[2]
    t0 = time.monotonic() + 0.2
    time.sleep(3.3)
    t1 = time.monotonic()

    def times(mtype: str) -> list[float]:
        return [t for t, m in c.messages(mtype, since=t0) if t <= t1]

    hb_times = times("HEARTBEAT")
    gaps = [b - a for a, b in itertools.pairwise(hb_times)]
    assert len(hb_times) >= 3 and statistics.median(gaps) == pytest.approx(1.0, abs=0.05)
    for mtype in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD"):
        rate = rate_of(times(mtype))
        assert rate == pytest.approx(50.0, rel=0.10), (mtype, rate)
    assert 0.5 <= rate_of(times("SYS_STATUS")) <= 2.5
    assert len(times("SYSTEM_TIME")) >= 2
    print(f"heartbeat median gap {statistics.median(gaps):.3f} s; "
          f"LOCAL_POSITION_NED {rate_of(times('LOCAL_POSITION_NED')):.2f} Hz")
    # GLOBAL_POSITION_INT agrees with LOCAL_POSITION_NED through the home
    t_lp, lp = c.wait_for("LOCAL_POSITION_NED")
    _, gp = c.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms == lp.time_boot_ms,
                       since=t_lp)
    lat, lon, alt = mav.ned_to_global(mav.DEFAULT_HOME, lp.x, lp.y, lp.z)
    assert gp.lat == pytest.approx(lat * 1e7, abs=2) and gp.lon == pytest.approx(lon * 1e7, abs=2)
    assert gp.relative_alt == pytest.approx(-lp.z * 1000, abs=2)
    assert gp.alt == pytest.approx(alt * 1000, abs=2)
    hdg = math.degrees(math.atan2(lp.vy, lp.vx)) % 360
    assert min(abs(gp.hdg / 100 - hdg), 360 - abs(gp.hdg / 100 - hdg)) < 1.0


def test_parameter_protocol_round_trip(fleet_factory: Any, client_factory: Any) -> None:
    fleet = fleet_factory()
    c = client_factory(fleet.ports[0])
    t0 = time.monotonic()
    c.send(ml.MAVLink_param_request_list_message(1, 1))
    _, first = c.wait_for("PARAM_VALUE", timeout=3, since=t0)
    n = first.param_count
    deadline = time.monotonic() + 5
    while len({m.param_index for _, m in c.messages("PARAM_VALUE", since=t0)}) < n:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    values = {m.param_id: m for _, m in c.messages("PARAM_VALUE", since=t0)}
    assert len(values) == n == fleet.fleet.vehicles[0].params.count
    assert values["GUID_TIMEOUT"].param_type == ml.MAV_PARAM_TYPE_REAL32
    assert values["FS_GCS_ENABL"].param_type == ml.MAV_PARAM_TYPE_INT32
    assert values["SYSID_THISMAV"].param_value == 1.0
    assert sorted(m.param_index for m in values.values()) == list(range(n))

    def pv(name: str) -> Any:
        return lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name

    echo = c.request(ml.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 2.5, ml.MAV_PARAM_TYPE_REAL32),
                     pv("GUID_TIMEOUT"))
    assert echo.param_value == pytest.approx(2.5) and echo.param_count == n
    rejected = c.request(ml.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 99.0, ml.MAV_PARAM_TYPE_REAL32),
                         pv("GUID_TIMEOUT"))
    assert rejected.param_value == pytest.approx(2.5)  # unchanged value echoed, as ArduPilot
    by_name = c.request(ml.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", -1), pv("GUID_TIMEOUT"))
    assert by_name.param_value == pytest.approx(2.5)
    idx = values["FS_LONG_TIMEOUT"].param_index
    by_index = c.request(ml.MAVLink_param_request_read_message(1, 1, b"", idx), pv("FS_LONG_TIMEOUT"))
    assert by_index.param_index == idx
    rounded = c.request(ml.MAVLink_param_set_message(1, 1, b"FS_GCS_ENABL", 1.2, ml.MAV_PARAM_TYPE_INT32),
                        pv("FS_GCS_ENABL"))
    assert rounded.param_value == 1.0
    assert fleet.call(lambda: fleet.fleet.vehicles[0].params.get("GUID_TIMEOUT")) == pytest.approx(2.5)


def test_commands_modes_and_stream_control(fleet_factory: Any, client_factory: Any) -> None:
    fleet = fleet_factory()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.wait_for(hb_from(1, GUIDED), timeout=3)

    def cmd(command: int, *params: float) -> Any:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        return c.request(ml.MAVLink_command_long_message(1, 1, command, 0, *p),
                         ack_for(command))

    flag = ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert cmd(ml.MAV_CMD_DO_SET_MODE, flag, LOITER).result == ml.MAV_RESULT_ACCEPTED
    c.wait_for(hb_from(1, LOITER), timeout=2.5)
    c.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "LOITER" in m.text, timeout=2,
               since=time.monotonic() - 2)
    assert cmd(ml.MAV_CMD_DO_SET_MODE, flag, int(mav.PlaneMode.AUTO)).result == ml.MAV_RESULT_DENIED
    assert cmd(ml.MAV_CMD_DO_SET_MODE, flag, 99).result == ml.MAV_RESULT_DENIED
    # SET_MODE message, acknowledged the ArduPilot way
    ack = c.request(ml.MAVLink_set_mode_message(1, flag, GUIDED), ack_for(ml.MAVLINK_MSG_ID_SET_MODE))
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    c.wait_for(hb_from(1, GUIDED), timeout=2.5)
    assert cmd(ml.MAV_CMD_COMPONENT_ARM_DISARM, 7).result == ml.MAV_RESULT_DENIED
    assert cmd(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ml.MAV_RESULT_ACCEPTED
    assert cmd(ml.MAV_CMD_DO_CHANGE_SPEED, 0, 25.0, -1).result == ml.MAV_RESULT_ACCEPTED
    assert cmd(ml.MAV_CMD_DO_CHANGE_SPEED, 0, 500.0, -1).result == ml.MAV_RESULT_DENIED
    assert cmd(ml.MAV_CMD_DO_FLIGHTTERMINATION, 1).result == ml.MAV_RESULT_UNSUPPORTED
    assert cmd(ml.MAV_CMD_REQUEST_MESSAGE, 12345).result == ml.MAV_RESULT_UNSUPPORTED
    # DO_REPOSITION as COMMAND_INT: 300 m north-east of home, relative altitude
    lat, lon, _ = mav.ned_to_global(mav.DEFAULT_HOME, 300.0, 300.0, 0.0)
    t0 = time.monotonic()
    c.send(ml.MAVLink_command_int_message(1, 1, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                          ml.MAV_CMD_DO_REPOSITION,
                                          0, 0, -1, ml.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0,
                                          mav.deg_to_e7(lat), mav.deg_to_e7(lon), 100.0))
    _, ack = c.wait_for(ack_for(ml.MAV_CMD_DO_REPOSITION), since=t0)
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    _, tgt = c.wait_for("POSITION_TARGET_LOCAL_NED", timeout=2, since=t0)
    assert (tgt.x, tgt.y) == (pytest.approx(300.0, abs=0.5), pytest.approx(300.0, abs=0.5))
    bad = c.request(ml.MAVLink_command_int_message(1, 1, ml.MAV_FRAME_BODY_FRD, ml.MAV_CMD_DO_REPOSITION,
                                                   0, 0, -1, 0, 0, 0, 1, 1, 100.0),
                    ack_for(ml.MAV_CMD_DO_REPOSITION))
    assert bad.result == ml.MAV_RESULT_DENIED

    # message intervals: GET reports the default, SET changes it for this peer, -1 disables, 0 restores
    def interval(mid: int) -> int:
        t0 = time.monotonic()
        c.command_long(1, ml.MAV_CMD_GET_MESSAGE_INTERVAL, mid)
        _, mi = c.wait_for(lambda m: m.get_type() == "MESSAGE_INTERVAL" and m.message_id == mid, since=t0)
        return int(mi.interval_us)

    lpn = ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert interval(lpn) == 20000
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 100000).result == ml.MAV_RESULT_ACCEPTED
    assert interval(lpn) == 100000
    t0 = time.monotonic() + 0.1
    time.sleep(1.2)
    n = len([1 for t, _ in c.messages("LOCAL_POSITION_NED", since=t0) if t < t0 + 1.0])
    assert 8 <= n <= 12
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, -1).result == ml.MAV_RESULT_ACCEPTED
    assert interval(lpn) == -1
    t0 = time.monotonic() + 0.1
    time.sleep(0.5)
    assert c.messages("LOCAL_POSITION_NED", since=t0) == []
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 0).result == ml.MAV_RESULT_ACCEPTED
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == ml.MAV_RESULT_DENIED
    c.wait_for("LOCAL_POSITION_NED", timeout=1)
    # REQUEST_DATA_STREAM: POSITION group at 5 Hz, then stopped
    c.send(ml.MAVLink_request_data_stream_message(1, 1, ml.MAV_DATA_STREAM_POSITION, 5, 1))
    t0 = time.monotonic() + 0.15
    time.sleep(1.2)
    n_gp = len([1 for t, _ in c.messages("GLOBAL_POSITION_INT", since=t0) if t < t0 + 1.0])
    assert 4 <= n_gp <= 6
    assert c.messages("ATTITUDE", since=t0)  # other groups unchanged
    c.send(ml.MAVLink_request_data_stream_message(1, 1, ml.MAV_DATA_STREAM_POSITION, 0, 0))
    t0 = time.monotonic() + 0.3
    time.sleep(0.6)
    assert c.messages("GLOBAL_POSITION_INT", since=t0) == []
    # TIMESYNC: tc1 = our time (ns), ts1 echoed
    t0 = time.monotonic()
    c.send(ml.MAVLink_timesync_message(0, 123456789))
    _, ts = c.wait_for(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789, since=t0)
    assert ts.tc1 > 0
    # legacy AUTOPILOT_VERSION_REQUEST and REQUEST_AUTOPILOT_CAPABILITIES
    c.request(ml.MAVLink_autopilot_version_request_message(1, 1), "AUTOPILOT_VERSION")
    assert cmd(ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == ml.MAV_RESULT_ACCEPTED
    # a command for another system is ignored and counted
    before = fleet.fleet.link(1).stats.rx_wrong_target
    t0 = time.monotonic()
    c.send(ml.MAVLink_command_long_message(42, 1, ml.MAV_CMD_DO_SET_MODE, 0, flag, MANUAL, 0, 0, 0, 0, 0))
    c.wait_for("HEARTBEAT", timeout=2.5, since=t0)
    assert not [m for _, m in c.messages("COMMAND_ACK", since=t0)]
    assert fleet.fleet.link(1).stats.rx_wrong_target == before + 1
    assert fleet.fleet.vehicles[0].mode == GUIDED


def test_gps_raw_int_and_extended_sys_state_streams(fleet_factory: Any, client_factory: Any) -> None:
    """GPS_RAW_INT (2 Hz) and EXTENDED_SYS_STATE (1 Hz) by default, fields consistent with
    GLOBAL_POSITION_INT; SET_MESSAGE_INTERVAL / REQUEST_MESSAGE / REQUEST_DATA_STREAM drive them."""
    gps_id, ess_id = ml.MAVLINK_MSG_ID_GPS_RAW_INT, ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
    fleet = fleet_factory()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.wait_for(hb_from(1, GUIDED), timeout=3)
    t0 = time.monotonic() + 0.2
    time.sleep(4.4)
    window = [(t, m) for t, m in c.messages(since=t0) if t < t0 + 4.0]
    gps = [m for _, m in window if m.get_type() == "GPS_RAW_INT"]
    ess = [m for _, m in window if m.get_type() == "EXTENDED_SYS_STATE"]
    assert 7 <= len(gps) <= 9, len(gps)  # 2 Hz over 4 s
    assert 3 <= len(ess) <= 5, len(ess)  # 1 Hz over 4 s
    assert all(m.vtol_state == ml.MAV_VTOL_STATE_UNDEFINED for m in ess)  # not a VTOL
    assert all(m.landed_state == ml.MAV_LANDED_STATE_IN_AIR for m in ess)
    gpi = [m for _, m in window if m.get_type() == "GLOBAL_POSITION_INT"]
    for g in gps:
        assert g.fix_type == ml.GPS_FIX_TYPE_3D_FIX and g.satellites_visible == 10, g
        assert 0 < g.eph < 300 and 0 < g.epv < 500 and g.h_acc > 0 and g.v_acc > 0, g
        # same home conversion as GLOBAL_POSITION_INT: the sample of the same physics step matches
        ref = min(gpi, key=lambda m: abs(m.time_boot_ms - g.time_usec / 1000.0))
        dt = abs(ref.time_boot_ms - g.time_usec / 1000.0) / 1000.0
        tol_e7 = (0.5 + 35.0 * dt) / 111_000.0 * 1e7 / math.cos(math.radians(mav.DEFAULT_HOME.lat_deg))
        assert abs(g.lat - ref.lat) <= tol_e7 and abs(g.lon - ref.lon) <= tol_e7, (g, ref)
        assert g.alt == pytest.approx(ref.alt, abs=1000) and g.alt_ellipsoid == g.alt
        speed = math.hypot(ref.vx, ref.vy)  # cm/s
        assert g.vel == pytest.approx(speed, abs=30), (g, ref)
        cog = math.degrees(math.atan2(ref.vy, ref.vx)) % 360.0
        assert abs((g.cog / 100.0 - cog + 180.0) % 360.0 - 180.0) < 10.0, (g, ref)
    _, st = c.wait_for("SYS_STATUS", timeout=2)
    assert (st.voltage_battery, st.battery_remaining) == (12600, 100)

    def cmd(command: int, *params: float) -> Any:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        return c.request(ml.MAVLink_command_long_message(1, 1, command, 0, *p), ack_for(command))

    def interval(mid: int) -> int:
        t0 = time.monotonic()
        c.command_long(1, ml.MAV_CMD_GET_MESSAGE_INTERVAL, mid)
        _, mi = c.wait_for(lambda m: m.get_type() == "MESSAGE_INTERVAL" and m.message_id == mid, since=t0)
        return int(mi.interval_us)

    def rate(mtype: str, seconds: float = 2.0) -> int:
        t0 = time.monotonic() + 0.15
        time.sleep(seconds + 0.3)
        return len([1 for t, _ in c.messages(mtype, since=t0) if t < t0 + seconds])

    assert (interval(gps_id), interval(ess_id)) == (500000, 1000000)
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ess_id, 100000).result == ml.MAV_RESULT_ACCEPTED
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, gps_id, 200000).result == ml.MAV_RESULT_ACCEPTED
    assert (interval(gps_id), interval(ess_id)) == (200000, 100000)
    t0 = time.monotonic() + 0.15
    time.sleep(2.3)
    n_ess = len([1 for t, _ in c.messages("EXTENDED_SYS_STATE", since=t0) if t < t0 + 2.0])
    n_gps = len([1 for t, _ in c.messages("GPS_RAW_INT", since=t0) if t < t0 + 2.0])
    assert 17 <= n_ess <= 23 and 9 <= n_gps <= 11, (n_ess, n_gps)  # 10 Hz and 5 Hz
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ess_id, -1).result == ml.MAV_RESULT_ACCEPTED
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, gps_id, -1).result == ml.MAV_RESULT_ACCEPTED
    t0 = time.monotonic() + 0.3
    time.sleep(1.2)
    assert c.messages("EXTENDED_SYS_STATE", since=t0) == [] and c.messages("GPS_RAW_INT", since=t0) == []
    # REQUEST_MESSAGE while the streams are off: one message each
    for mid, mtype in ((gps_id, "GPS_RAW_INT"), (ess_id, "EXTENDED_SYS_STATE")):
        t0 = time.monotonic()
        assert cmd(ml.MAV_CMD_REQUEST_MESSAGE, mid).result == ml.MAV_RESULT_ACCEPTED
        c.wait_for(mtype, timeout=1, since=t0)
    # REQUEST_DATA_STREAM EXTENDED_STATUS at 4 Hz carries both (ArduPilot's SRx_EXT_STAT group)
    c.send(ml.MAVLink_request_data_stream_message(1, 1, ml.MAV_DATA_STREAM_EXTENDED_STATUS, 4, 1))
    assert 3 <= rate("GPS_RAW_INT", 1.0) <= 5
    assert 3 <= len([1 for _, m in c.messages("EXTENDED_SYS_STATE", since=time.monotonic() - 1.2)]) <= 6
    # every message the vehicle can produce takes an interval, e.g. HOME_POSITION (off by default)
    home_id = ml.MAVLINK_MSG_ID_HOME_POSITION
    assert interval(home_id) == -1
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, home_id, 500000).result == ml.MAV_RESULT_ACCEPTED
    assert 1 <= rate("HOME_POSITION", 1.0) <= 3
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == ml.MAV_RESULT_DENIED
    raw_imu = ml.MAVLINK_MSG_ID_RAW_IMU  # a message the vehicle cannot produce
    assert cmd(ml.MAV_CMD_SET_MESSAGE_INTERVAL, raw_imu, 1000).result == ml.MAV_RESULT_DENIED
    assert interval(raw_imu) == 0  # "not available"
