"""Loopback tests of the simulated fleet's MAVLink endpoint with a real client on the wire:
GUIDED tracking, failsafes, faults and link cuts.

The fleet runs in-process (its own thread and event loop), or as a subprocess where timing
matters, on ephemeral 127.0.0.1 ports; the client is a plain UDP socket plus pymavlink's codec.
Every wait has a timeout.
"""

from __future__ import annotations

import itertools
import json
import math
import statistics
import time
from typing import Any

import pytest

from protocol import mavlink as mav
from protocol.mavlink import mavlink2 as ml
from tests.conftest import MavClient, ack_for, control
from tests.vehicle_endpoint_support import (
    FAILSAFE_LATE_S,
    LOITER,
    MANUAL,
    RTL,
    TIMING_EARLY_S,
    TRACKING_MAX_M,
    TRACKING_RMS_M,
    fleet_subprocess,
    hb_from,
    link_stats,
    no_link_errors,
    param_echo,
)

pytestmark = pytest.mark.timeout(60)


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
    fp, c = fleet_subprocess(fleet_process_factory, client_factory)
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
    st = link_stats(fp)
    assert st["setpoints_accepted"] > 300 and st["setpoints_rejected"] == 0
    no_link_errors(fp)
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
    fp, c = fleet_subprocess(fleet_process_factory, client_factory)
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
    t_mode, _ = c.wait_for(hb_from(1, LOITER), timeout=3, since=t_last)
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
    no_link_errors(fp)


def test_gcs_heartbeat_failsafe_fires_on_time(fleet_process_factory: Any, client_factory: Any) -> None:
    fp, c = fleet_subprocess(fleet_process_factory, client_factory)  # client: sysid 255 = MAV_GCS_SYSID
    c.heartbeat()
    c.set_interval(1, ml.MAVLINK_MSG_ID_HEARTBEAT, 50.0)
    for name, value in (("FS_GCS_ENABL", 1), ("FS_LONG_TIMEOUT", 1.5), ("FS_LONG_ACTN", 1)):
        c.request(ml.MAVLink_param_set_message(1, 1, name.encode(), float(value), ml.MAV_PARAM_TYPE_REAL32),
                  param_echo(name, value))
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
    t_mode, _ = c.wait_for(hb_from(1, RTL), timeout=3, since=t_last)
    t_text, _ = c.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "Failsafe On" in m.text,
                           timeout=1, since=t_last)
    err = (t_mode - t_last) - 1.5
    print(f"FS_LONG_TIMEOUT 1.5 s: RTL seen after {t_mode - t_last:.3f} s (error {err:+.3f}); "
          f"STATUSTEXT error {(t_text - t_last) - 1.5:+.3f}")
    err_text = (t_text - t_last) - 1.5
    # never early; late by at most a step + a heartbeat interval + delivery (measured +0.008 s)
    assert -TIMING_EARLY_S <= err < FAILSAFE_LATE_S and -TIMING_EARLY_S <= err_text < FAILSAFE_LATE_S
    _, hb = c.wait_for(hb_from(1, RTL), timeout=1)
    assert hb.system_status == ml.MAV_STATE_CRITICAL
    c.heartbeat()  # the GCS is back: failsafe clears, mode stays RTL (ArduPlane)
    c.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "Cleared" in m.text, timeout=2)
    no_link_errors(fp)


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
