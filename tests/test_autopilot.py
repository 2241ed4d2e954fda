"""vehicle_sim.model.autopilot: guidance in GUIDED/LOITER/RTL/MANUAL, fake time, 100 Hz stepping."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from protocol import mavlink as pm
from protocol.mavlink import PlaneMode
from vehicle_sim.model.autopilot import Autopilot, Setpoint
from vehicle_sim.model.dynamics import AirframeParams, PlaneState
from vehicle_sim.model.params import ParamStore
from vehicle_sim.model.vehicle import SimVehicle

V0 = 10.0 * math.pi
DT = 0.01
V3 = tuple[float, float, float]
Ref = Callable[[float], tuple[V3, V3, V3]]


def circle_ref(radius: float = 200.0, speed: float = V0, centre: tuple[float, float] = (0.0, 200.0)) -> Ref:
    """Clockwise circle through the origin heading north (centre 200 m east), at ``speed``."""
    w = speed / radius

    def ref(t: float) -> tuple[V3, V3, V3]:
        th = w * t
        n = centre[0] + radius * math.sin(th)
        e = centre[1] - radius * math.cos(th)
        vn, ve = speed * math.cos(th), speed * math.sin(th)
        an, ae = -speed * w * math.sin(th), speed * w * math.cos(th)
        return (n, e, -100.0), (vn, ve, 0.0), (an, ae, 0.0)

    return ref


def line_ref(heading_rad: float = math.radians(30.0), speed: float = V0) -> Ref:
    def ref(t: float) -> tuple[V3, V3, V3]:
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        return (speed * t * c, speed * t * s, -100.0), (speed * c, speed * s, 0.0), (0.0, 0.0, 0.0)

    return ref


def fly_stream(
    v: SimVehicle, ref: Ref, seconds: float, *, with_acc: bool, rate_hz: float = 50.0, t0: float = 0.0
) -> list[float]:
    """Step at 100 Hz, send the reference at ``rate_hz``; returns the position error at every step."""
    every = round(1.0 / (rate_hz * DT))
    errs = []
    for k in range(1, round(seconds / DT) + 1):
        t = t0 + k * DT
        if k % every == 0:
            p, vel, acc = ref(t)
            assert v.on_setpoint(Setpoint(p, vel, acc if with_acc else None), t)
        v.step(t, DT)
        p, _, _ = ref(t)
        errs.append(math.hypot(v.state.north_m - p[0], v.state.east_m - p[1]))
    return errs


@pytest.mark.parametrize("with_acc", [True, False])
def test_tracks_200m_circle_at_operating_speed(with_acc: bool) -> None:
    v = SimVehicle(1, initial=PlaneState(-30.0, 20.0, 100.0, V0, 0.3))
    errs = fly_stream(v, circle_ref(), 60.0, with_acc=with_acc)
    settled = max(errs[round(20.0 / DT):])
    assert errs[0] > 30.0
    assert settled < 5.0
    # measured: 0.015 m with acceleration feedforward, 0.64 m with the estimated feedforward
    assert settled < (0.1 if with_acc else 1.0)
    tel = v.telemetry()
    # steady turn: the commanded sideslip is the model's circle sideslip (~ -0.49 rad: right turn)
    assert tel.beta_cmd_rad == pytest.approx(-v.airframe.turn_beta_rad(V0, 200.0, tel.thrust_cmd_n), abs=0.05)
    assert tel.roll_rad > 0.3  # right bank, atan(V^2 / (R g)) = 0.47 rad
    assert tel.airspeed_mps == pytest.approx(V0, abs=0.5)


def test_tracks_straight_line_from_an_offset() -> None:
    v = SimVehicle(1, initial=PlaneState(50.0, -40.0, 100.0, 25.0, 0.0))
    errs = fly_stream(v, line_ref(), 40.0, with_acc=False)
    assert errs[0] > 50.0
    assert max(errs[round(20.0 / DT):]) < 0.2


def test_tracks_reference_that_starts_behind() -> None:
    """A reference 300 m behind the plane: it must turn around (not stall), then track."""
    v = SimVehicle(1, initial=PlaneState(300.0, 0.0, 100.0, V0, 0.0))
    errs = fly_stream(v, line_ref(0.0), 90.0, with_acc=True)
    assert max(errs[round(70.0 / DT):]) < 5.0
    assert v.telemetry().airspeed_mps > 12.0


def _radius_and_rate(v: SimVehicle, centre: tuple[float, float], seconds: float) -> tuple[list[float], float]:
    radii, bearings = [], []
    t = v.t_s
    for _ in range(round(seconds / DT)):
        t += DT
        v.step(t, DT)
        dn, de = v.state.north_m - centre[0], v.state.east_m - centre[1]
        radii.append(math.hypot(dn, de))
        bearings.append(math.atan2(de, dn))
    rate = float(np.mean(np.diff(np.unwrap(bearings)))) / DT
    return radii, rate


def test_guided_without_setpoint_loiters_at_entry_point() -> None:
    start = PlaneState(100.0, 50.0, 100.0, V0, 0.0)
    v = SimVehicle(1, initial=start)
    assert v.mode == PlaneMode.GUIDED and v.armed
    radii, rate = _radius_and_rate(v, (100.0, 50.0), 120.0)
    assert max(abs(r - 200.0) for r in radii[round(60.0 / DT):]) < 5.0
    assert rate == pytest.approx(V0 / 200.0, rel=0.1)  # clockwise (bearing increases)
    assert v.mode == PlaneMode.GUIDED


@pytest.mark.parametrize("radius", [200, -150])
def test_loiter_circles_entry_point_at_wp_loiter_rad(radius: int) -> None:
    params = ParamStore({pm.WP_LOITER_RAD: radius})
    v = SimVehicle(1, params=params, initial=PlaneState(0.0, 0.0, 80.0, 25.0, 1.0))
    assert v.set_mode(PlaneMode.LOITER, 0.0)
    radii, rate = _radius_and_rate(v, (0.0, 0.0), 120.0)
    assert max(abs(r - abs(radius)) for r in radii[round(60.0 / DT):]) < 5.0
    assert math.copysign(1.0, rate) == math.copysign(1.0, radius)
    assert v.state.speed_mps == pytest.approx(V0, abs=0.3)
    assert v.state.alt_m == 80.0


def test_change_speed_sets_loiter_speed() -> None:
    v = SimVehicle(1)
    assert v.change_speed(25.0)
    assert not v.change_speed(5.0) and not v.change_speed(100.0)
    _radius_and_rate(v, (0.0, 0.0), 40.0)
    assert v.state.speed_mps == pytest.approx(25.0, abs=0.2)


def test_rtl_flies_home_then_loiters() -> None:
    v = SimVehicle(1, initial=PlaneState(2000.0, -1500.0, 100.0, V0, 0.5))
    assert v.set_mode(PlaneMode.RTL, 0.0)
    radii, _ = _radius_and_rate(v, (0.0, 0.0), 200.0)
    assert radii[0] > 2400.0
    assert max(abs(r - 200.0) for r in radii[round(150.0 / DT):]) < 5.0
    assert v.mode == PlaneMode.RTL


def test_manual_holds_trim_command() -> None:
    v = SimVehicle(1, initial=PlaneState(0.0, 0.0, 100.0, 20.0, 0.4))
    assert v.set_mode(PlaneMode.MANUAL, 0.0)
    v.step(0.01, 0.01)
    tel = v.telemetry()
    assert (tel.thrust_cmd_n, tel.beta_cmd_rad) == (10.0, 0.0)
    _radius_and_rate(v, (0.0, 0.0), 60.0)
    assert v.state.psi_v_rad == pytest.approx(0.4)
    assert v.state.speed_mps == pytest.approx(V0, rel=0.02)


def test_position_only_setpoint_is_a_loiter_target_without_timeout() -> None:
    v = SimVehicle(1)
    assert v.on_setpoint(Setpoint((1000.0, 500.0, -100.0), None, None), 0.0)
    radii, _ = _radius_and_rate(v, (1000.0, 500.0), 150.0)
    assert max(abs(r - 200.0) for r in radii[round(100.0 / DT):]) < 5.0
    assert v.mode == PlaneMode.GUIDED  # no GUID_TIMEOUT for a position target


def test_setpoints_accepted_only_in_guided() -> None:
    v = SimVehicle(1)
    sp = Setpoint((0.0, 0.0, -100.0), (V0, 0.0, 0.0), None)
    assert v.on_setpoint(sp, 0.0)
    for mode in (PlaneMode.LOITER, PlaneMode.RTL, PlaneMode.MANUAL):
        assert v.set_mode(mode, 0.0)
        assert not v.on_setpoint(sp, 0.0)
    assert not SimVehicle(2).on_setpoint(Setpoint(None, None, (1.0, 0.0, 0.0)), 0.0)  # acceleration only


def test_velocity_only_setpoint_sets_course_and_speed() -> None:
    v = SimVehicle(1)
    t = 0.0
    for _ in range(2000):
        t += DT
        v.on_setpoint(Setpoint(None, (0.0, -25.0, 0.0), None), t)
        v.step(t, DT)
    assert v.telemetry().heading_deg == pytest.approx(270.0, abs=1.0)
    assert v.state.speed_mps == pytest.approx(25.0, abs=0.3)


def test_commands_respect_limits() -> None:
    """A far, fast reference: thrust in [0, 45] N and |beta| <= 1 rad at every step."""
    v = SimVehicle(1, initial=PlaneState(0.0, 0.0, 100.0, V0, 0.0))
    t = 0.0
    for _ in range(3000):
        t += DT
        v.on_setpoint(Setpoint((-2000.0, 3000.0, -100.0), (0.0, 60.0, 0.0), None), t)
        v.step(t, DT)
        tel = v.telemetry()
        assert 0.0 <= tel.thrust_cmd_n <= 45.0 and abs(tel.beta_cmd_rad) <= 1.0
        assert 0.0 <= tel.throttle_pct <= 100.0
    assert v.state.speed_mps <= 45.5  # AIRSPEED_MAX


def test_autopilot_is_usable_directly() -> None:
    ap = Autopilot(ParamStore(), AirframeParams())
    s = PlaneState(0.0, 0.0, 100.0, V0, 0.0)
    ap.reset_position_targets(s)
    cmd = ap.command(0.0, s)
    assert 0.0 <= cmd.thrust_n <= 45.0 and abs(cmd.beta_rad) <= 1.0
    assert ap.set_mode(int(PlaneMode.GUIDED), 0.0, s) == []  # same mode: no re-entry
    ev = ap.set_mode(int(PlaneMode.LOITER), 1.0, s)
    assert [e.kind for e in ev] == ["mode"] and ev[0].text == "Mode LOITER"
