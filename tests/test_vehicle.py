"""vehicle_sim.model.vehicle: facade, failsafes (timing at 100 Hz), modes, params, formation start."""

from __future__ import annotations

import math

import pytest

from protocol import mavlink as mav
from protocol.mavlink import PlaneMode
from vehicle_sim.model.dynamics import PlaneState
from vehicle_sim.model.params import PARAM_SPECS, ParamError, ParamStore
from vehicle_sim.model.vehicle import Setpoint, SimVehicle, VehicleEvent, line_formation

V0 = 10.0 * math.pi
DT = 0.01


def _sp(t: float) -> Setpoint:
    return Setpoint((V0 * t, 0.0, -100.0), (V0, 0.0, 0.0), None)


def run(
    v: SimVehicle,
    t_end: float,
    *,
    setpoints_until: float = -1.0,
    hb_until: float = -1.0,
    hb_from: float = math.inf,
    hb_sysid: int = 255,
    t0: float = 0.0,
) -> list[VehicleEvent]:
    """100 Hz steps; setpoints at 50 Hz until ``setpoints_until``; GCS heartbeats at 1 Hz (t <= hb_until
    or t >= hb_from)."""
    events: list[VehicleEvent] = []
    k0 = round(t0 / DT)
    for k in range(k0 + 1, round(t_end / DT) + 1):
        t = k * DT
        if k % 2 == 0 and t <= setpoints_until + 1e-9:
            v.on_setpoint(_sp(t), t)
        if k % 100 == 0 and (t <= hb_until + 1e-9 or t >= hb_from - 1e-9):
            v.on_gcs_heartbeat(hb_sysid, t)
        events += v.step(t, DT)
    return events


def _first(events: list[VehicleEvent], kind: str) -> VehicleEvent:
    matches = [e for e in events if e.kind == kind]
    assert matches, f"no {kind!r} event in {[(e.kind, e.text) for e in events]}"
    return matches[0]


def test_initial_state_is_armed_guided_at_operating_point() -> None:
    v = SimVehicle(3, t0_s=5.0)
    tel = v.telemetry()
    assert v.sysid == 3 and v.params.get(mav.SYSID_THISMAV) == 3
    assert tel.mode == PlaneMode.GUIDED == v.mode and tel.armed and v.armed
    assert tel.t_s == 5.0 and tel.airspeed_mps == pytest.approx(V0)
    assert tel.groundspeed_mps == tel.airspeed_mps
    assert tel.throttle_pct == pytest.approx(100.0 * 10.0 / 45.0)
    assert tel.heading_deg == 0.0 and tel.roll_rad == 0.0 and tel.pitch_rad == 0.0
    assert tel.pos_ned_m == (0.0, 0.0, -100.0)
    assert tel.failsafe is None and not tel.link_cut and tel.setpoint is None


def test_telemetry_after_setpoint() -> None:
    v = SimVehicle(1)
    assert v.on_setpoint(_sp(0.0), 0.0)
    v.step(0.01, 0.01)
    tel = v.telemetry()
    assert tel.setpoint == _sp(0.0)
    assert tel.t_s == 0.01
    vn, ve, vd = tel.vel_ned_mps
    assert math.hypot(vn, ve) == pytest.approx(tel.groundspeed_mps) and vd == 0.0
    assert tel.yaw_rad == pytest.approx(math.atan2(ve, vn))


@pytest.mark.parametrize("timeout", [3.0, 1.5])
def test_guided_timeout_to_loiter_on_time(timeout: float) -> None:
    v = SimVehicle(1, params=ParamStore({mav.GUID_TIMEOUT: timeout}))
    events = run(v, 10.0 + timeout + 3.0, setpoints_until=10.0)
    ev = _first(events, "guided_timeout")
    assert abs(ev.t_s - (10.0 + timeout)) <= 0.2
    mode_ev = _first(events, "mode")
    assert mode_ev.t_s == ev.t_s and "LOITER" in mode_ev.text
    assert v.mode == PlaneMode.LOITER
    # loiter centre = where the timeout happened; further setpoints are refused
    assert v.autopilot.loiter_center_ne_m[0] == pytest.approx(V0 * ev.t_s, abs=5.0)
    assert not v.on_setpoint(_sp(20.0), 20.0)


def test_no_guided_timeout_before_first_setpoint() -> None:
    v = SimVehicle(1)
    events = run(v, 20.0)
    assert not [e for e in events if e.kind in ("guided_timeout", "mode")]
    assert v.mode == PlaneMode.GUIDED


def test_setpoint_stream_keeps_guided() -> None:
    v = SimVehicle(1)
    events = run(v, 20.0, setpoints_until=20.0)
    assert not [e for e in events if e.kind == "guided_timeout"] and v.mode == PlaneMode.GUIDED


def test_gcs_failsafe_rtl_on_time_and_recovery_keeps_mode() -> None:
    v = SimVehicle(1, params=ParamStore({mav.FS_GCS_ENABL: 1}))
    events = run(v, 30.0, setpoints_until=30.0, hb_until=10.0, hb_from=25.0)
    fs = _first(events, "failsafe")
    assert abs(fs.t_s - (10.0 + 5.0)) <= 0.2  # last heartbeat at 10 s, FS_LONG_TIMEOUT 5 s
    assert fs.severity == 2 and "RTL" in fs.text
    rtl = [e for e in events if e.kind == "mode"]
    assert rtl and rtl[0].t_s == fs.t_s and "RTL" in rtl[0].text
    clear = _first(events, "failsafe_clear")
    assert clear.t_s == pytest.approx(25.0)
    # ArduPlane: the mode is not restored when the failsafe clears
    assert v.mode == PlaneMode.RTL and v.telemetry().failsafe is None
    assert v.set_mode(PlaneMode.GUIDED, 30.0) and v.mode == PlaneMode.GUIDED


def test_gcs_failsafe_reports_while_active() -> None:
    v = SimVehicle(1, params=ParamStore({mav.FS_GCS_ENABL: 1}))
    run(v, 20.0, hb_until=5.0)
    assert v.telemetry().failsafe == "gcs" and v.mode == PlaneMode.RTL


def test_no_gcs_failsafe_when_disabled() -> None:
    v = SimVehicle(1)  # FS_GCS_ENABL = 0 (ArduPlane default)
    events = run(v, 30.0, setpoints_until=30.0, hb_until=5.0)
    assert not [e for e in events if e.kind == "failsafe"] and v.mode == PlaneMode.GUIDED


def test_no_gcs_failsafe_before_gcs_seen_and_only_mav_gcs_sysid_counts() -> None:
    v = SimVehicle(1, params=ParamStore({mav.FS_GCS_ENABL: 1}))
    events = run(v, 20.0, hb_until=20.0, hb_sysid=200)  # heartbeats from someone else only
    assert not [e for e in events if e.kind == "failsafe"]
    v2 = SimVehicle(1, params=ParamStore({mav.FS_GCS_ENABL: 1, mav.MAV_GCS_SYSID: 200}))
    events = run(v2, 20.0, hb_until=20.0, hb_sysid=200)
    assert not [e for e in events if e.kind == "failsafe"]
    events = run(v2, 40.0, hb_until=25.0, hb_sysid=255, t0=20.0)  # 255 is not the GCS of v2 now
    assert abs(_first(events, "failsafe").t_s - 25.0) <= 0.2


@pytest.mark.parametrize(
    ("action", "start_mode", "expected"),
    [
        (1, PlaneMode.GUIDED, PlaneMode.RTL),
        (0, PlaneMode.GUIDED, PlaneMode.GUIDED),  # continue in an auto mode
        (0, PlaneMode.MANUAL, PlaneMode.RTL),
        (2, PlaneMode.GUIDED, PlaneMode.LOITER),  # glide -> hold here (FBWA not simulated)
        (1, PlaneMode.RTL, PlaneMode.RTL),
    ],
)
def test_fs_long_actn(action: int, start_mode: PlaneMode, expected: PlaneMode) -> None:
    v = SimVehicle(1, params=ParamStore({mav.FS_GCS_ENABL: 1, mav.FS_LONG_ACTN: action}))
    assert v.set_mode(start_mode, 0.0)
    events = run(v, 12.0, hb_until=2.0)
    assert abs(_first(events, "failsafe").t_s - 7.0) <= 0.2
    assert v.mode == expected


def test_failsafe_fires_once_and_disabling_clears() -> None:
    v = SimVehicle(1, params=ParamStore({mav.FS_GCS_ENABL: 1}))
    events = run(v, 20.0, hb_until=1.0)
    assert len([e for e in events if e.kind == "failsafe"]) == 1
    v.set_param(mav.FS_GCS_ENABL, 0, 20.0)
    events = v.step(20.01, DT)
    assert _first(events, "failsafe_clear") and v.telemetry().failsafe is None


def test_unsupported_modes_rejected() -> None:
    v = SimVehicle(1)
    for mode in (PlaneMode.FBWA, PlaneMode.AUTO, PlaneMode.CIRCLE, PlaneMode.QHOVER, 9, 99, -1):
        assert not v.set_mode(int(mode), 0.0)
        assert v.mode == PlaneMode.GUIDED
    assert v.step(0.01, DT) == []
    for mode in mav.SUPPORTED_MODES:
        assert v.set_mode(int(mode), 1.0) and v.mode == mode


def test_mode_events_are_queued_for_next_step() -> None:
    v = SimVehicle(1)
    assert v.set_mode(PlaneMode.LOITER, 0.5)
    events = v.step(0.51, DT)
    assert [(e.kind, e.t_s, e.text) for e in events] == [("mode", 0.5, "Mode LOITER")]
    assert v.step(0.52, DT) == []


def test_reposition_switches_to_guided_and_loiters_there() -> None:
    v = SimVehicle(1)
    assert v.set_mode(PlaneMode.LOITER, 0.0)
    assert v.reposition(1500.0, -800.0, 150.0, 0.0)
    assert v.mode == PlaneMode.GUIDED
    t = 0.0
    radii = []
    for _ in range(round(150.0 / DT)):
        t += DT
        v.step(t, DT)
        radii.append(math.hypot(v.state.north_m - 1500.0, v.state.east_m + 800.0))
    assert max(abs(r - 200.0) for r in radii[round(110.0 / DT):]) < 5.0
    assert v.state.alt_m == 100.0  # altitude held
    assert not v.reposition(math.nan, 0.0, None, t)


def test_arm_disarm() -> None:
    v = SimVehicle(1)
    assert v.arm(True, 0.0)
    assert not v.arm(False, 0.0)  # flying: ArduPlane refuses a plain disarm
    assert v.armed
    assert v.arm(False, 0.0, force=True) and not v.armed
    events = v.step(0.01, DT)
    assert [e.kind for e in events] == ["arm"]
    assert v.telemetry().thrust_cmd_n == 0.0 and not v.telemetry().armed


def test_set_param_validation_and_events() -> None:
    v = SimVehicle(1)
    assert v.set_param("guid_timeout", 2.5, 1.0) == 2.5
    assert v.set_param(mav.FS_LONG_ACTN, 1.4, 1.0) == 1.0  # int param rounded
    ev = v.step(1.01, DT)
    assert [(e.kind, e.t_s) for e in ev] == [("param", 1.0), ("param", 1.0)]
    assert ev[0].text == "GUID_TIMEOUT = 2.5"
    with pytest.raises(ParamError, match="outside"):
        v.set_param(mav.GUID_TIMEOUT, 10.0, 1.0)
    with pytest.raises(ParamError, match="outside"):
        v.set_param(mav.SIM_FLT_MU_P, 1.5, 1.0)
    with pytest.raises(ParamError, match="did you mean GUID_TIMEOUT"):
        v.set_param("GUID_TIMEOT", 1.0, 1.0)
    with pytest.raises(ParamError, match="read-only"):
        v.set_param(mav.SYSID_THISMAV, 9, 1.0)
    assert v.set_param(mav.SYSID_THISMAV, 1, 1.0) == 1.0
    with pytest.raises(ParamError):
        v.set_param(mav.WP_LOITER_RAD, math.inf, 1.0)
    assert v.params.get(mav.GUID_TIMEOUT) == 2.5


def test_param_store_api() -> None:
    ps = ParamStore()
    names = ps.names()
    assert names == [s.name for s in PARAM_SPECS] and ps.count == len(names) == len(ps)
    required = {
        mav.SIM_FLT_TYPE, mav.SIM_FLT_MU_P, mav.SIM_FLT_MU_B, mav.SIM_FLT_PERIOD, mav.SIM_FLT_START,
        mav.SIM_SAT_ENABLE, mav.SIM_SAT_P_MAX, mav.SIM_SAT_B_MAX, mav.SIM_LINK_CUT, mav.GUID_TIMEOUT,
        mav.FS_GCS_ENABL, mav.FS_LONG_TIMEOUT, mav.FS_LONG_ACTN, mav.MAV_GCS_SYSID, mav.SYSID_THISMAV,
        mav.WP_LOITER_RAD, mav.AIRSPEED_CRUISE, mav.SIGNING_REQUIRE,
    }
    assert required <= set(names) and all(len(n) <= 16 for n in names)
    for i, n in enumerate(names):
        assert ps.index(n) == i and ps.name_at(i) == n
    with pytest.raises(ParamError):
        ps.name_at(len(names))
    defaults = ps.as_dict()
    assert defaults[mav.GUID_TIMEOUT] == 3.0 and defaults[mav.FS_GCS_ENABL] == 0
    assert defaults[mav.FS_LONG_TIMEOUT] == 5.0 and defaults[mav.FS_LONG_ACTN] == 1
    assert defaults[mav.MAV_GCS_SYSID] == 255 and defaults[mav.WP_LOITER_RAD] == 200
    assert defaults[mav.AIRSPEED_CRUISE] == pytest.approx(31.4159, abs=1e-3)
    assert defaults[mav.SIM_SAT_P_MAX] == 45 and defaults[mav.SIM_SAT_B_MAX] == 1
    assert defaults[mav.SIM_FLT_PERIOD] == 20
    off = [n for n in names if n.startswith("SIM_") and "MAX" not in n and "PERIOD" not in n]
    assert len(off) == 8 and all(defaults[n] == 0 for n in off)
    assert ps.spec(mav.FS_GCS_ENABL).is_int and not ps.spec(mav.GUID_TIMEOUT).is_int
    assert "GUID_TIMEOUT\x00\x00\x00\x00" in ps and ps.get("GUID_TIMEOUT\x00\x00") == 3.0
    seen: list[tuple[str, float]] = []
    unsubscribe = ps.subscribe(lambda n, val: seen.append((n, val)))
    version = ps.version
    ps.set(mav.WP_LOITER_RAD, 150.2)
    assert seen == [(mav.WP_LOITER_RAD, 150.0)] and ps.version == version + 1
    unsubscribe()
    ps.set(mav.WP_LOITER_RAD, 100)
    assert len(seen) == 1
    with pytest.raises(ParamError, match="unknown parameter"):
        ParamStore({"NOPE": 1.0})
    with pytest.raises(ParamError, match="outside"):
        ParamStore({mav.FS_GCS_ENABL: 2})
    with pytest.raises(ParamError, match="not a number"):
        ps.set(mav.WP_LOITER_RAD, "abc")  # type: ignore[arg-type]


def test_large_steps_are_substepped() -> None:
    a = SimVehicle(1)
    b = SimVehicle(1)
    for k in range(1, 51):  # 0.02 s steps = the sub-step of a 0.1 s step
        a.step(k * 0.02, 0.02)
    for k in range(1, 11):
        b.step(k * 0.1, 0.1)
    assert a.state.north_m == pytest.approx(b.state.north_m, abs=1e-9)
    assert a.state.east_m == pytest.approx(b.state.east_m, abs=1e-9)
    assert b.t_s == 1.0
    with pytest.raises(ValueError):
        a.step(2.0, -0.01)


def test_line_formation_geometry() -> None:
    states = line_formation(5)
    assert len(states) == 5
    leader = states[0]
    psi_v = 3.0 * math.pi / 4.0  # psi_V = -yaw, yaw = 225 deg (south-west), wrapped to (-pi, pi]
    assert (leader.north_m, leader.east_m, leader.speed_mps) == (0.0, 0.0, V0)
    assert leader.psi_v_rad == pytest.approx(psi_v) and leader.heading_deg == pytest.approx(225.0)
    v_n, v_e, _ = leader.vel_ned_mps
    assert (v_n, v_e) == (pytest.approx(-V0 / math.sqrt(2.0)), pytest.approx(-V0 / math.sqrt(2.0)))
    for i, s in enumerate(states[1:], start=1):
        # the paper's h_i = (10 i, 10 i) in (x, z) = (north, east), kept as printed
        assert (s.x_m, s.z_m) == (10.0 * i, 10.0 * i)
        assert s.alt_m == 100.0 and s.speed_mps == V0 and s.psi_v_rad == leader.psi_v_rad
        # ... and behind the leader: straight back along its track, 10 sqrt(2) i m
        along = (s.north_m * v_n + s.east_m * v_e) / V0
        across = (s.north_m * v_e - s.east_m * v_n) / V0
        assert along == pytest.approx(-10.0 * math.sqrt(2.0) * i) and across == pytest.approx(0.0, abs=1e-9)
    north = line_formation(3, heading_deg=0.0)  # the old layout: followers ahead and to the right
    assert [s.psi_v_rad for s in north] == [0.0, 0.0, 0.0] and north[2].heading_deg == 0.0
    east = line_formation(2, heading_deg=90.0)
    assert east[1].heading_deg == pytest.approx(90.0) and east[1].vel_ned_mps[1] == pytest.approx(V0)
    custom = line_formation(3, offsets_xz_m=[(-20.0, 5.0), (-40.0, -5.0)])
    assert (custom[2].north_m, custom[2].east_m) == (-40.0, -5.0)
    with pytest.raises(ValueError):
        line_formation(0)
    with pytest.raises(ValueError):
        line_formation(2, heading_deg=math.nan)
    fleet = [SimVehicle(i + 1, initial=s) for i, s in enumerate(states)]
    assert [f.sysid for f in fleet] == [1, 2, 3, 4, 5]


def test_formation_heading_from_the_fleet_file() -> None:
    from vehicle_sim.config import ConfigError, build_config
    from vehicle_sim.fleet import Fleet

    fleet = Fleet(build_config({"count": 3, "base_port": 0, "outs": []}))
    assert [round(v.state.heading_deg, 6) for v in fleet.vehicles] == [225.0] * 3
    centers = [v.autopilot.loiter_center_ne_m for v in fleet.vehicles]
    assert centers == [(0.0, 0.0), (10.0, 10.0), (20.0, 20.0)]
    fleet = Fleet(build_config({"count": 2, "base_port": 0, "outs": [],
                                "formation": {"heading_deg": 90.0, "spacing_m": 20.0}}))
    assert [round(v.state.heading_deg, 6) for v in fleet.vehicles] == [90.0, 90.0]
    assert (fleet.vehicles[1].state.north_m, fleet.vehicles[1].state.east_m) == (20.0, 20.0)
    with pytest.raises(ConfigError):
        build_config({"count": 2, "formation": {"heading_deg": 360.0}})


def test_event_texts_fit_statustext() -> None:
    v = SimVehicle(1, params=ParamStore({mav.FS_GCS_ENABL: 1}))
    events = run(v, 20.0, setpoints_until=5.0, hb_until=2.0)
    assert events and all(len(e.text) <= 50 for e in events)
    long = VehicleEvent(0.0, "x", "y" * 80, 6)
    assert len(long.text) == 50


def test_initial_state_override() -> None:
    v = SimVehicle(1, initial=PlaneState(1.0, 2.0, 50.0, 20.0, 0.5))
    assert v.telemetry().pos_ned_m == (1.0, 2.0, -50.0)
    assert v.telemetry().heading_deg == pytest.approx(360.0 - math.degrees(0.5))


def test_telemetry_snapshot_is_a_complete_frozen_telemetry() -> None:
    import dataclasses

    from vehicle_sim.model.vehicle import Telemetry

    v = SimVehicle(3, initial=PlaneState(5.0, -7.0, 120.0, 30.0, 0.4))
    v.step(0.01, 0.01)
    tel = v.telemetry()
    names = [f.name for f in dataclasses.fields(Telemetry)]
    assert sorted(vars(tel)) == sorted(names)  # every field set, nothing else
    # the values, from the initial state and the model's definitions (not from the snapshot itself)
    assert tel.t_s == pytest.approx(0.01) and tel.alt_m == 120.0 and tel.pos_ned_m[2] == -120.0
    n0, e0 = 5.0 + 30.0 * math.cos(0.4) * 0.01, -7.0 - 30.0 * math.sin(0.4) * 0.01  # one step at 30 m/s
    assert tel.pos_ned_m[:2] == (pytest.approx(n0, abs=2e-3), pytest.approx(e0, abs=2e-3))
    assert tel.airspeed_mps == tel.groundspeed_mps == pytest.approx(30.0, abs=0.05)
    assert math.hypot(*tel.vel_ned_mps[:2]) == pytest.approx(tel.airspeed_mps) and tel.vel_ned_mps[2] == 0.0
    assert tel.heading_deg == pytest.approx(360.0 - math.degrees(0.4), abs=0.5)  # psi_V = -yaw
    assert tel.roll_rad == pytest.approx(math.atan(tel.airspeed_mps * tel.yawspeed_radps / 9.80665))
    assert tel.pitch_rad == 0.0
    assert tel.throttle_pct == pytest.approx(100.0 * tel.thrust_n / 45.0)  # of thrust_max_n
    assert (tel.thrust_n, tel.beta_rad) == (tel.thrust_cmd_n, tel.beta_cmd_rad)  # no fault, no saturation
    assert tel.mode == PlaneMode.GUIDED and tel.armed and tel.setpoint is None
    assert not tel.link_cut and tel.failsafe is None and not tel.stalled
    assert isinstance(tel, Telemetry)
    with pytest.raises(dataclasses.FrozenInstanceError):
        tel.mode = 0  # type: ignore[misc]
    st = v.state  # the PlaneState properties the snapshot inlines
    assert tel.pos_ned_m == st.pos_ned_m and tel.vel_ned_mps == st.vel_ned_mps
    assert tel.yaw_rad == st.yaw_ned_rad and tel.heading_deg == st.heading_deg
