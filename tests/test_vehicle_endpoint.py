"""Loopback tests of the simulated fleet's MAVLink endpoint, with a real client on the wire.

The fleet runs in-process (its own thread and event loop) on ephemeral 127.0.0.1 ports; the client
is a plain UDP socket plus pymavlink's codec (and mavutil in one test). Timing assertions carry
tolerances; every wait has a timeout.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import random
import statistics
import time
from collections.abc import Callable
from typing import Any

import pytest

from protocol import mavlink as mav
from protocol.link import DeadlineScheduler
from protocol.mavlink import mavlink2 as ml
from tests.conftest import LOOPBACK, FleetProcess, MavClient, ack_for, control
from vehicle_sim.fault_schedule import FaultSchedule
from vehicle_sim.link import VehicleLink
from vehicle_sim.streams import vehicle_uid

pytestmark = pytest.mark.timeout(60)

#: Timing bounds of the loopback tests, with margins for ``pytest -n 2`` on two loaded cores (the
#: measured figures are printed; ``-s`` shows them). A failsafe may never fire early: the measured
#: error is at least the true one, so only float slack is allowed below zero.
TIMING_EARLY_S = 0.002
FAILSAFE_LATE_S = 0.1
TRACKING_MAX_M = 1.0
TRACKING_RMS_M = 0.5

GUIDED = int(mav.PlaneMode.GUIDED)
LOITER = int(mav.PlaneMode.LOITER)
RTL = int(mav.PlaneMode.RTL)
MANUAL = int(mav.PlaneMode.MANUAL)


def _hb_from(sysid: int, mode: int | None = None) -> Any:
    def pred(m: Any) -> bool:
        return (m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid
                and (mode is None or m.custom_mode == mode))
    return pred


def _rate(times: list[float]) -> float:
    return (len(times) - 1) / (times[-1] - times[0])


def _param_echo(name: str, value: float) -> Callable[[Any], bool]:
    """Matches the PARAM_VALUE that confirms ``name = value``."""
    return lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name and m.param_value == value


def _fleet_subprocess(fleet_process_factory: Any, client_factory: Any) -> tuple[FleetProcess, MavClient]:
    """One vehicle in its own process (its timing does not share the test's interpreter), a client on
    its port and the loopback control port (``stats``) for its counters."""
    fp: FleetProcess = fleet_process_factory("--count", "1", "--base-port", "0", "--no-out",
                                             "--control-port", "0", "--duration", "55")
    return fp, client_factory(fp.ports[1])


def _link_stats(fp: FleetProcess) -> dict[str, Any]:
    assert fp.control_port is not None
    stats: dict[str, Any] = json.loads(control(fp.control_port, "stats"))["vehicles"]["1"]
    return stats


def _no_link_errors(fp: FleetProcess) -> None:
    st = _link_stats(fp)
    assert (st["handler_errors"], st["step_errors"]) == (0, 0), st


# ------------------------------------------------------------------------- pure pieces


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
    from vehicle_sim.vehicle import SimVehicle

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
    from vehicle_sim.vehicle import SimVehicle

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
        _, hb = c.wait_for(_hb_from(sysid), timeout=3)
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
        rate = _rate(times(mtype))
        assert rate == pytest.approx(50.0, rel=0.10), (mtype, rate)
    assert 0.5 <= _rate(times("SYS_STATUS")) <= 2.5
    assert len(times("SYSTEM_TIME")) >= 2
    print(f"heartbeat median gap {statistics.median(gaps):.3f} s; "
          f"LOCAL_POSITION_NED {_rate(times('LOCAL_POSITION_NED')):.2f} Hz")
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
    c.wait_for(_hb_from(1, GUIDED), timeout=3)

    def cmd(command: int, *params: float) -> Any:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        return c.request(ml.MAVLink_command_long_message(1, 1, command, 0, *p),
                         ack_for(command))

    flag = ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert cmd(ml.MAV_CMD_DO_SET_MODE, flag, LOITER).result == ml.MAV_RESULT_ACCEPTED
    c.wait_for(_hb_from(1, LOITER), timeout=2.5)
    c.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "LOITER" in m.text, timeout=2,
               since=time.monotonic() - 2)
    assert cmd(ml.MAV_CMD_DO_SET_MODE, flag, int(mav.PlaneMode.AUTO)).result == ml.MAV_RESULT_DENIED
    assert cmd(ml.MAV_CMD_DO_SET_MODE, flag, 99).result == ml.MAV_RESULT_DENIED
    # SET_MODE message, acknowledged the ArduPilot way
    ack = c.request(ml.MAVLink_set_mode_message(1, flag, GUIDED), ack_for(ml.MAVLINK_MSG_ID_SET_MODE))
    assert ack.result == ml.MAV_RESULT_ACCEPTED
    c.wait_for(_hb_from(1, GUIDED), timeout=2.5)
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
    c.wait_for(_hb_from(1, GUIDED), timeout=3)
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


def _fleet_time_offset(c: MavClient) -> float:
    """local monotonic - fleet time, from the freshest LOCAL_POSITION_NED samples (min latency)."""
    samples = c.messages("LOCAL_POSITION_NED", since=time.monotonic() - 0.5)
    assert samples
    return min(t - m.time_boot_ms / 1000.0 for t, m in samples)


def _stream_and_measure(c: MavClient, ref: Any, t_start: float, t_end: float, t_eval: float,
                        mask: int, rate_hz: float = 25.0) -> list[float]:
    """Stream ref(t) setpoints (fleet time) until t_end; position errors of samples after t_eval."""
    offset = _fleet_time_offset(c)
    period = 1.0 / rate_hz
    next_send = time.monotonic()
    while True:
        now = time.monotonic()
        tf = now - offset
        if tf >= t_end:
            break
        (n, e), (vn, ve), (an, ae) = ref(tf)
        c.send(ml.MAVLink_set_position_target_local_ned_message(
            int(tf * 1000), 1, 1, ml.MAV_FRAME_LOCAL_NED, mask, n, e, -100.0, vn, ve, 0.0, an, ae, 0.0,
            0.0, 0.0))
        next_send += period
        time.sleep(max(0.0, next_send - time.monotonic()))
    errors = []
    for _, m in c.messages("LOCAL_POSITION_NED", since=t_start + offset):
        tf = m.time_boot_ms / 1000.0
        if t_eval <= tf <= t_end:
            (n, e), _, _ = ref(tf)
            errors.append(math.hypot(m.x - n, m.y - e))
    return errors


def test_setpoint_stream_tracked_straight_and_on_circle(fleet_process_factory: Any,
                                                       client_factory: Any) -> None:
    fp, c = _fleet_subprocess(fleet_process_factory, client_factory)
    c.heartbeat()
    _, lp = c.wait_for("LOCAL_POSITION_NED", timeout=3)
    v0 = 10.0 * math.pi
    t_a = lp.time_boot_ms / 1000.0 + 0.2
    p_a = (lp.x + lp.vx * 0.2, lp.y + lp.vy * 0.2)
    chi0 = math.atan2(lp.vy, lp.vx)
    # straight line along the current course at the operating speed (position + velocity, 0x09C0)
    def straight(tf: float) -> Any:
        s = v0 * (tf - t_a)
        return ((p_a[0] + s * math.cos(chi0), p_a[1] + s * math.sin(chi0)),
                (v0 * math.cos(chi0), v0 * math.sin(chi0)), (0.0, 0.0))

    t_b = t_a + 5.0
    err_line = _stream_and_measure(c, straight, t_a, t_b, t_a + 2.0, mav.TYPE_MASK_POS_VEL)
    # then a right turn onto the 200 m circle at 10*pi m/s (omega = pi/20), acceleration feedforward
    r, w = 200.0, v0 / 200.0
    (pb_n, pb_e), _, _ = straight(t_b)
    centre = (pb_n - r * math.sin(chi0), pb_e + r * math.cos(chi0))

    def circle(tf: float) -> Any:
        chi = chi0 + w * (tf - t_b)
        return ((centre[0] + r * math.sin(chi), centre[1] - r * math.cos(chi)),
                (v0 * math.cos(chi), v0 * math.sin(chi)), (-v0 * w * math.sin(chi), v0 * w * math.cos(chi)))

    err_circle = _stream_and_measure(c, circle, t_b, t_b + 11.0, t_b + 4.0, mav.TYPE_MASK_POS_VEL_ACC)
    assert len(err_line) > 100 and len(err_circle) > 250
    def rms(errs: list[float]) -> float:
        return float(statistics.fmean(e * e for e in errs) ** 0.5)

    print(f"tracking: straight max {max(err_line):.2f} m rms {rms(err_line):.2f} m; "
          f"circle max {max(err_circle):.2f} m rms {rms(err_circle):.2f} m")
    # measured 0.05-0.3 m max; the bound leaves room for setpoints delayed on a loaded machine
    assert max(err_line) < TRACKING_MAX_M and max(err_circle) < TRACKING_MAX_M
    assert rms(err_line) < TRACKING_RMS_M and rms(err_circle) < TRACKING_RMS_M
    st = _link_stats(fp)
    assert st["setpoints_accepted"] > 300 and st["setpoints_rejected"] == 0
    _no_link_errors(fp)
    # the active setpoint is reported back
    _, tgt = c.wait_for("POSITION_TARGET_LOCAL_NED", timeout=1, since=time.monotonic() - 1)
    assert tgt.coordinate_frame == ml.MAV_FRAME_LOCAL_NED


def test_setpoint_stream_converges_from_an_offset(fleet_factory: Any, client_factory: Any) -> None:
    """A reference 40 m to the side and 30 m ahead of the plane: the error shrinks below 5 m and stays."""
    fleet = fleet_factory()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    _, lp = c.wait_for("LOCAL_POSITION_NED", timeout=3)
    v0 = 10.0 * math.pi
    t_a = lp.time_boot_ms / 1000.0 + 0.2
    chi0 = math.atan2(lp.vy, lp.vx)
    along, side = 30.0, 40.0  # m: ahead along the course, to the right of it
    p_a = (lp.x + lp.vx * 0.2 + along * math.cos(chi0) - side * math.sin(chi0),
           lp.y + lp.vy * 0.2 + along * math.sin(chi0) + side * math.cos(chi0))

    def offset_line(tf: float) -> Any:
        s = v0 * (tf - t_a)
        return ((p_a[0] + s * math.cos(chi0), p_a[1] + s * math.sin(chi0)),
                (v0 * math.cos(chi0), v0 * math.sin(chi0)), (0.0, 0.0))

    errs = _stream_and_measure(c, offset_line, t_a, t_a + 16.0, t_a, mav.TYPE_MASK_POS_VEL)
    assert len(errs) > 500
    first, settled = errs[:25], errs[len(errs) * 3 // 4:]  # first 0.5 s; last 4 s
    print(f"offset convergence: start {statistics.fmean(first):.1f} m, last 4 s max {max(settled):.2f} m")
    assert statistics.fmean(first) > 30.0  # the offset was really there
    assert max(settled) < 5.0


def test_guided_timeout_failsafe_fires_on_time(fleet_process_factory: Any, client_factory: Any) -> None:
    fp, c = _fleet_subprocess(fleet_process_factory, client_factory)
    c.heartbeat()
    c.request(ml.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 1.0, ml.MAV_PARAM_TYPE_REAL32),
              lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_TIMEOUT"
              and m.param_value == 1.0)
    c.set_interval(1, ml.MAVLINK_MSG_ID_HEARTBEAT, 50.0)  # 20 ms heartbeat resolution for the timing
    _, lp = c.wait_for("LOCAL_POSITION_NED", timeout=3)
    v0 = 10.0 * math.pi
    t_last = 0.0
    for _ in range(25):  # 1 s of 25 Hz position+velocity setpoints ahead of the plane
        _, lp = c.wait_for("LOCAL_POSITION_NED", timeout=1)
        c.send(ml.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, ml.MAV_FRAME_LOCAL_NED, mav.TYPE_MASK_POS_VEL, lp.x + 5.0, lp.y, -100.0, v0, 0.0, 0.0,
            0, 0, 0, 0, 0))
        t_last = time.monotonic()
        time.sleep(0.03)
    t_mode, _ = c.wait_for(_hb_from(1, LOITER), timeout=3, since=t_last)
    t_text, txt = c.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "Guided timeout" in m.text,
                             timeout=1, since=t_last)
    err_hb = (t_mode - t_last) - 1.0
    err_text = (t_text - t_last) - 1.0
    print(f"GUID_TIMEOUT 1.0 s: mode change seen after {t_mode - t_last:.3f} s (error {err_hb:+.3f}), "
          f"STATUSTEXT after {t_text - t_last:.3f} s (error {err_text:+.3f})")
    # never early (the vehicle receives the last setpoint after t_last, and the client sees the mode
    # after it changed), and late by at most one 100 Hz step plus the 20 ms heartbeat interval plus
    # loopback delivery on a loaded machine (measured +0.008 s STATUSTEXT, +0.02 s heartbeat)
    assert -TIMING_EARLY_S <= err_text < FAILSAFE_LATE_S and -TIMING_EARLY_S <= err_hb < FAILSAFE_LATE_S
    assert txt.severity == ml.MAV_SEVERITY_WARNING
    _no_link_errors(fp)


def test_gcs_heartbeat_failsafe_fires_on_time(fleet_process_factory: Any, client_factory: Any) -> None:
    fp, c = _fleet_subprocess(fleet_process_factory, client_factory)  # client: sysid 255 = MAV_GCS_SYSID
    c.heartbeat()
    c.set_interval(1, ml.MAVLINK_MSG_ID_HEARTBEAT, 50.0)
    for name, value in (("FS_GCS_ENABL", 1), ("FS_LONG_TIMEOUT", 1.5), ("FS_LONG_ACTN", 1)):
        c.request(ml.MAVLink_param_set_message(1, 1, name.encode(), float(value), ml.MAV_PARAM_TYPE_REAL32),
                  _param_echo(name, value))
    other = client_factory(fp.ports[1], sysid=200)  # heartbeats of another GCS do not count
    t_last = 0.0
    for _ in range(10):
        c.heartbeat()
        other.heartbeat()
        t_last = time.monotonic()
        time.sleep(0.1)
    for _ in range(25):
        other.heartbeat()
        time.sleep(0.08)
        if [1 for _, m in c.messages("HEARTBEAT", since=t_last) if m.custom_mode == RTL]:
            break
    t_mode, _ = c.wait_for(_hb_from(1, RTL), timeout=3, since=t_last)
    t_text, _ = c.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "Failsafe On" in m.text,
                           timeout=1, since=t_last)
    err = (t_mode - t_last) - 1.5
    print(f"FS_LONG_TIMEOUT 1.5 s: RTL seen after {t_mode - t_last:.3f} s (error {err:+.3f}); "
          f"STATUSTEXT error {(t_text - t_last) - 1.5:+.3f}")
    err_text = (t_text - t_last) - 1.5
    # never early; late by at most a step + a heartbeat interval + delivery (measured +0.008 s)
    assert -TIMING_EARLY_S <= err < FAILSAFE_LATE_S and -TIMING_EARLY_S <= err_text < FAILSAFE_LATE_S
    _, hb = c.wait_for(_hb_from(1, RTL), timeout=1)
    assert hb.system_status == ml.MAV_STATE_CRITICAL
    c.heartbeat()  # the GCS is back: failsafe clears, mode stays RTL (ArduPlane)
    c.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "Cleared" in m.text, timeout=2)
    _no_link_errors(fp)


def test_fault_parameter_halves_thrust(fleet_factory: Any, client_factory: Any) -> None:
    fleet = fleet_factory()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    flag = ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    c.request(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_DO_SET_MODE, 0, flag, MANUAL, 0, 0, 0, 0, 0),
              ack_for(ml.MAV_CMD_DO_SET_MODE))
    c.set_interval(1, ml.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, 20.0)

    def sample(since: float) -> tuple[float, float, float]:
        def nv(name: str) -> float:
            return c.wait_for(lambda m: m.get_type() == "NAMED_VALUE_FLOAT" and m.name == name,
                              timeout=2, since=since)[1].value
        thr = c.wait_for("VFR_HUD", timeout=2, since=since)[1].throttle
        return nv("THRUST"), nv("THR_CMD"), thr

    thrust0, cmd0, thr0 = sample(time.monotonic() + 0.3)
    assert thrust0 == pytest.approx(cmd0) and thrust0 > 1.0
    for name, value in (("SIM_FLT_MU_P", 0.5), ("SIM_FLT_TYPE", 1)):
        c.request(ml.MAVLink_param_set_message(1, 1, name.encode(), float(value), ml.MAV_PARAM_TYPE_REAL32),
                  lambda m, n=name: m.get_type() == "PARAM_VALUE" and m.param_id == n)
    _, lp0 = c.wait_for("VFR_HUD", timeout=1)
    thrust1, cmd1, thr1 = sample(time.monotonic() + 0.2)
    print(f"SIM_FLT_MU_P=0.5: thrust {thrust0:.2f} -> {thrust1:.2f} N (cmd {cmd0:.2f} -> {cmd1:.2f}), "
          f"throttle {thr0} -> {thr1} %")
    assert thrust1 == pytest.approx(0.5 * cmd1, rel=1e-3)  # (1 - mu) of the command
    assert cmd1 == pytest.approx(cmd0, rel=1e-3)  # MANUAL: trim command unchanged
    assert abs(thr1 - thr0 / 2) <= 1  # integer percent
    # and the plane slows down as the model predicts (less thrust than drag)
    t_wait = time.monotonic() + 2.0
    _, lp1 = c.wait_for("VFR_HUD", timeout=3, since=t_wait)
    assert lp1.airspeed < lp0.airspeed - 0.3


def test_link_cut_silences_and_out_of_band_restore(fleet_factory: Any, client_factory: Any) -> None:
    fleet = fleet_factory(control_port=0)
    ctl = fleet.fleet.control_port
    assert ctl
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.wait_for("LOCAL_POSITION_NED", timeout=3)
    c.set_param(1, "SIM_LINK_CUT", 1)  # the cut is requested over MAVLink (its echo is lost with the link)
    deadline = time.monotonic() + 2
    while not fleet.fleet.vehicles[0].link_cut:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    t_cut = time.monotonic() + 0.05
    c.set_param(1, "SIM_LINK_CUT", 0)  # a cut link cannot be un-cut over itself
    c.heartbeat()
    time.sleep(1.0)
    assert c.messages(since=t_cut) == []
    st = fleet.fleet.link(1).stats
    assert st.rx_dropped_link_cut >= 2 and st.tx_dropped_link_cut > 50
    assert fleet.fleet.vehicles[0].link_cut
    assert control(ctl, "get 1 SIM_LINK_CUT") == "ok 1 SIM_LINK_CUT 1"
    t_restore = time.monotonic()
    assert control(ctl, "restore 1") == "ok 1"
    t_back, _ = c.wait_for("LOCAL_POSITION_NED", timeout=1, since=t_restore)
    print(f"link cut: silent {t_restore - t_cut:.2f} s, telemetry back {t_back - t_restore:.3f} s "
          "after restore")
    c.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "restored" in m.text, timeout=1, since=t_restore)
    stats = json.loads(control(ctl, "stats"))
    assert stats["vehicles"]["1"]["rx_dropped_link_cut"] >= 2


def test_scheduled_link_cut_and_restore_from_fleet_file(fleet_factory: Any, client_factory: Any) -> None:
    fleet = fleet_factory(faults=[{"at_s": 1.0, "param": "SIM_LINK_CUT", "value": 1, "restore_at_s": 2.0}])
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    t0 = time.monotonic()
    deadline = t0 + 5
    while not [m for _, m in c.messages("LOCAL_POSITION_NED", since=t0) if m.time_boot_ms > 2300]:
        assert time.monotonic() < deadline, "telemetry did not come back after the scheduled restore"
        c.heartbeat()
        time.sleep(0.1)
    stamps = sorted(m.time_boot_ms for _, m in c.messages("LOCAL_POSITION_NED", since=t0))
    gaps = [(a, b) for a, b in itertools.pairwise(stamps) if b - a > 100]
    assert len(gaps) == 1
    a, b = gaps[0]
    print(f"scheduled cut: last sample {a} ms, first after restore {b} ms")
    assert a == pytest.approx(1000, abs=30) and b == pytest.approx(2000, abs=30)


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
    _, hb = signed.wait_for(_hb_from(1), timeout=3)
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
    return int(c.wait_for(_hb_from(sysid), timeout=3, since=since)[1].custom_mode)


def test_merged_port_routes_targeted_messages_to_their_vehicle(fleet_factory: Any, merged_gcs: Any) -> None:
    gcs = merged_gcs
    fleet = fleet_factory(count=3, outs=[f"{LOOPBACK}:{gcs.port}"])
    ports = fleet.ports
    for sid in (1, 2, 3):
        gcs.wait_for(_hb_from(sid), timeout=3)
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
        t_rtl, _ = gcs.wait_for(_hb_from(sid, RTL), timeout=4, since=t_last)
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
    gcs.wait_for(_hb_from(2), timeout=3)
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
    c.wait_for(_hb_from(1), timeout=3)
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
