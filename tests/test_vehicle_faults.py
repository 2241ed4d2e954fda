"""vehicle_sim.model.faults and the SIM_* parameters acting on a SimVehicle (Tables 1/2 of the paper)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol import mavlink as mav
from protocol.faults import NO_FAULT, FaultKind
from protocol.mavlink import PlaneMode
from vehicle_sim.model.autopilot import Setpoint
from vehicle_sim.model.dynamics import ActuatorCommand, AirframeParams, PlaneState
from vehicle_sim.model.faults import FaultConfig, apply
from vehicle_sim.model.params import ParamStore
from vehicle_sim.model.vehicle import SimVehicle

V0 = 10.0 * math.pi
DT = 0.01
AF = AirframeParams()


def _steps(v: SimVehicle, t_end: float, circle: bool = False) -> None:
    """Step to ``t_end`` at 100 Hz; with ``circle`` stream the paper's 200 m circle (clockwise) at 50 Hz."""
    k = round(v.t_s / DT)
    w = V0 / 200.0
    while k * DT < t_end - 1e-9:
        k += 1
        t = k * DT
        if circle and k % 2 == 0:
            th = w * t
            v.on_setpoint(Setpoint((200.0 * math.sin(th), 200.0 - 200.0 * math.cos(th), -100.0),
                                   (V0 * math.cos(th), V0 * math.sin(th), 0.0),
                                   (-V0 * w * math.sin(th), V0 * w * math.cos(th), 0.0)), t)
        v.step(t, DT)


def test_from_params_mapping() -> None:
    ps = ParamStore()
    cfg = FaultConfig.from_params(ps, now_s=7.0)
    assert cfg == FaultConfig(NO_FAULT, None, False)
    ps.set(mav.SIM_FLT_TYPE, 1)
    ps.set(mav.SIM_FLT_MU_P, 0.1)
    ps.set(mav.SIM_FLT_MU_B, 0.2)
    cfg = FaultConfig.from_params(ps, now_s=7.0)
    assert cfg.fault.kind == FaultKind.CONSTANT and cfg.fault.rates == (0.1, 0.2) and cfg.fault.start_s == 7.0
    assert cfg.rates(6.9) == (0.0, 0.0) and cfg.rates(7.0) == pytest.approx((0.1, 0.2))
    ps.set(mav.SIM_FLT_START, 20.0)  # absolute vehicle time
    assert FaultConfig.from_params(ps, now_s=7.0).fault.start_s == 20.0
    ps.set(mav.SIM_FLT_TYPE, 3)
    cfg = FaultConfig.from_params(ps, now_s=7.0)
    assert cfg.fault.kind == FaultKind.FAILURE and cfg.rates(25.0) == (1.0, 1.0)
    ps.set(mav.SIM_FLT_TYPE, 2)
    ps.set(mav.SIM_FLT_MU_P, 0.9)
    ps.set(mav.SIM_FLT_MU_B, 0.9)
    ps.set(mav.SIM_FLT_START, 0.0)
    cfg = FaultConfig.from_params(ps, now_s=0.0, boot_s=0.0)
    # Table 2 scenario 2: mu_P = 0.9 sin^2(pi t / 20), mu_beta = 0.9 cos^2(pi t / 20)
    for t in (0.0, 5.0, 10.0, 33.0):
        mp, mb = cfg.rates(t)
        assert mp == pytest.approx(0.9 * math.sin(math.pi * t / 20.0) ** 2, abs=1e-12)
        assert mb == pytest.approx(0.9 * math.cos(math.pi * t / 20.0) ** 2, abs=1e-12)
    ps.set(mav.SIM_SAT_ENABLE, 1)
    ps.set(mav.SIM_LINK_CUT, 1)
    cfg = FaultConfig.from_params(ps)
    assert cfg.saturation is not None
    assert cfg.saturation.hi == (45.0, 1.0) and cfg.saturation.lo == (-45.0, -1.0)
    assert cfg.link_cut


@given(st.floats(-100.0, 100.0), st.floats(-3.0, 3.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_apply_is_fault_times_saturation(p: float, beta: float, mu_p: float, mu_b: float) -> None:
    ps = ParamStore({mav.SIM_FLT_TYPE: 1, mav.SIM_FLT_MU_P: mu_p, mav.SIM_FLT_MU_B: mu_b,
                     mav.SIM_SAT_ENABLE: 1, mav.SIM_SAT_P_MAX: 20.0, mav.SIM_SAT_B_MAX: 0.5})
    out = apply(FaultConfig.from_params(ps), ActuatorCommand(p, beta), 1.0)
    assert out.thrust_n == pytest.approx((1 - mu_p) * max(-20.0, min(20.0, p)), abs=1e-9)
    assert out.beta_rad == pytest.approx((1 - mu_b) * max(-0.5, min(0.5, beta)), abs=1e-9)
    assert abs(out.thrust_n) <= 20.0 + 1e-9 and abs(out.beta_rad) <= 0.5 + 1e-9


def test_constant_fault_halves_thrust_and_speed_settles_at_model_equilibrium() -> None:
    """mu_P = 0.5 under the constant MANUAL command P0: m V' = 0.5 P0 - c_D V^2 -> V = V0 sqrt(0.5)."""
    v = SimVehicle(1)
    assert v.set_mode(PlaneMode.MANUAL, 0.0)
    _steps(v, 1.0)
    v.set_param(mav.SIM_FLT_MU_P, 0.5, 1.0)
    v.set_param(mav.SIM_FLT_TYPE, 1, 1.0)  # SIM_FLT_START = 0: from now
    _steps(v, 1.5)
    tel = v.telemetry()
    assert tel.thrust_n == pytest.approx(0.5 * tel.thrust_cmd_n) and tel.thrust_cmd_n == 10.0
    assert tel.beta_rad == tel.beta_cmd_rad == 0.0
    _steps(v, 21.0)
    # m V' = Pe - c V^2 from V0 > Ve = sqrt(Pe / c):  V(t) = Ve (1 + k e^-s) / (1 - k e^-s),
    # k = (V0 - Ve) / (V0 + Ve), s = 2 c Ve t / m  (t = 20 s after the fault)
    c = AF.drag_coeff_kg_per_m
    ve = math.sqrt(5.0 / c)
    k = (V0 - ve) / (V0 + ve)
    decay = k * math.exp(-2.0 * c * ve * 20.0 / AF.mass_kg)
    assert v.state.speed_mps == pytest.approx(ve * (1 + decay) / (1 - decay), rel=2e-3)
    _steps(v, 200.0)
    assert v.state.speed_mps == pytest.approx(V0 * math.sqrt(0.5), rel=2e-3)


def test_constant_fault_in_guided_autopilot_compensates_thrust() -> None:
    """With mu_P = 0.5 in GUIDED the autopilot commands ~ twice the drag to hold the speed on the circle."""
    v = SimVehicle(1)
    v.set_param(mav.SIM_FLT_TYPE, 1, 0.0)
    v.set_param(mav.SIM_FLT_MU_P, 0.5, 0.0)
    _steps(v, 40.0, circle=True)
    tel = v.telemetry()
    assert tel.thrust_n == pytest.approx(0.5 * tel.thrust_cmd_n)
    assert tel.thrust_cmd_n == pytest.approx(2.0 * AF.drag_n(tel.airspeed_mps), rel=0.15)
    assert tel.airspeed_mps == pytest.approx(V0, abs=1.5)


def test_failure_zero_thrust_speed_decays() -> None:
    v = SimVehicle(1)
    _steps(v, 2.0, circle=True)
    v.set_param(mav.SIM_FLT_TYPE, 3, 2.0)
    _steps(v, 2.5, circle=True)
    tel = v.telemetry()
    assert tel.thrust_n == 0.0 and tel.beta_rad == 0.0
    assert tel.thrust_cmd_n > 0.0  # the autopilot still asks
    _steps(v, 32.0, circle=True)
    # no thrust: m V' = -c_D V^2  ->  V(30 s) = V0 / (1 + c_D V0 30 / m) (within the 0.5 s before the fault)
    expected = V0 / (1.0 + AF.drag_coeff_kg_per_m * V0 * 30.0 / AF.mass_kg)
    assert v.state.speed_mps == pytest.approx(expected, rel=0.03)
    assert not v.telemetry().stalled
    _steps(v, 62.0, circle=True)  # V(60 s) = 10.8 m/s < 12 m/s stall speed
    assert v.telemetry().stalled and v.state.speed_mps > 0.0


def test_sincos_fault_follows_table2_profile() -> None:
    ps = ParamStore({mav.SIM_FLT_TYPE: 2, mav.SIM_FLT_MU_P: 0.9, mav.SIM_FLT_MU_B: 0.9})
    v = SimVehicle(1, params=ps, t0_s=100.0)
    for t_rel in (5.0, 10.0, 15.0):
        _steps(v, 100.0 + t_rel, circle=False)
        tel = v.telemetry()
        mu_p = 0.9 * math.sin(math.pi * t_rel / 20.0) ** 2
        mu_b = 0.9 * math.cos(math.pi * t_rel / 20.0) ** 2
        # last sub-step was at t - dt
        mu_p_prev = 0.9 * math.sin(math.pi * (t_rel - DT) / 20.0) ** 2
        mu_b_prev = 0.9 * math.cos(math.pi * (t_rel - DT) / 20.0) ** 2
        assert tel.thrust_n == pytest.approx((1 - mu_p_prev) * tel.thrust_cmd_n, rel=1e-9)
        assert tel.beta_rad == pytest.approx((1 - mu_b_prev) * tel.beta_cmd_rad, rel=1e-9, abs=1e-12)
        assert abs(mu_p - mu_p_prev) < 0.01 and abs(mu_b - mu_b_prev) < 0.01


def test_fault_start_in_the_future() -> None:
    v = SimVehicle(1)
    v.set_param(mav.SIM_FLT_START, 20.0, 0.0)
    v.set_param(mav.SIM_FLT_TYPE, 3, 0.0)
    _steps(v, 19.9)
    assert v.telemetry().thrust_n > 0.0
    _steps(v, 20.1)
    assert v.telemetry().thrust_n == 0.0


def test_saturation_clips_applied_commands() -> None:
    v = SimVehicle(1, initial=PlaneState(-30.0, 20.0, 100.0, V0, 0.3))
    v.set_param(mav.SIM_SAT_B_MAX, 0.2, 0.0)
    v.set_param(mav.SIM_SAT_P_MAX, 8.0, 0.0)
    v.set_param(mav.SIM_SAT_ENABLE, 1, 0.0)
    max_beta_cmd = 0.0
    t = 0.0
    while t < 30.0:
        _steps(v, t + 0.5, circle=True)
        t = v.t_s
        tel = v.telemetry()
        assert abs(tel.beta_rad) <= 0.2 + 1e-12 and abs(tel.thrust_n) <= 8.0 + 1e-12
        max_beta_cmd = max(max_beta_cmd, abs(tel.beta_cmd_rad))
    assert max_beta_cmd > 0.4  # the 200 m circle needs ~0.49 rad: the command is clipped
    # with |beta| <= 0.2 rad the tightest turn has radius m V^2 / ((P + Y_beta) 0.2) > 200 m
    assert v.state.speed_mps < V0  # 8 N < the 10 N drag at V0


def test_saturation_off_by_default_commands_pass() -> None:
    v = SimVehicle(1)
    _steps(v, 5.0, circle=True)
    tel = v.telemetry()
    assert (tel.thrust_n, tel.beta_rad) == (tel.thrust_cmd_n, tel.beta_cmd_rad)
    assert v.faults.saturation is None


def test_link_cut_flag_and_event() -> None:
    v = SimVehicle(1)
    assert not v.link_cut
    v.set_param(mav.SIM_LINK_CUT, 1, 3.0)
    assert v.link_cut and v.telemetry().link_cut
    events = v.step(3.01, DT)
    cut = [e for e in events if e.kind == "link_cut"]
    assert len(cut) == 1 and cut[0].t_s == 3.0 and cut[0].severity == 4
    v.set_param(mav.SIM_LINK_CUT, 0, 4.0)
    assert not v.link_cut
    assert [e.text for e in v.step(4.01, DT) if e.kind == "link_cut"] == ["SIM link restored"]
    v.set_param(mav.SIM_LINK_CUT, 0, 5.0)  # unchanged: no link event
    assert not [e for e in v.step(5.01, DT) if e.kind == "link_cut"]


def test_params_set_directly_on_store_also_apply() -> None:
    ps = ParamStore()
    v = SimVehicle(1, params=ps)
    _steps(v, 1.0)
    ps.set(mav.SIM_FLT_TYPE, 3)
    _steps(v, 1.1)
    assert v.telemetry().thrust_n == 0.0


@given(st.sampled_from([0, 1, 2, 3]), st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.5, 40.0),
       st.floats(0.0, 30.0), st.booleans(), st.floats(-60.0, 60.0), st.floats(-1.5, 1.5),
       st.floats(0.0, 100.0))
def test_scalar_apply_matches_shared_vectorized_model(kind: int, mu_p: float, mu_b: float, period: float,
                                                      start: float, sat: bool, p: float, b: float,
                                                      t: float) -> None:
    from vehicle_sim.model.faults import apply_reference

    params = ParamStore({mav.SIM_FLT_TYPE: kind, mav.SIM_FLT_MU_P: mu_p, mav.SIM_FLT_MU_B: mu_b,
                         mav.SIM_FLT_PERIOD: period, mav.SIM_FLT_START: start,
                         mav.SIM_SAT_ENABLE: int(sat), mav.SIM_SAT_P_MAX: 45.0, mav.SIM_SAT_B_MAX: 1.0})
    cfg = FaultConfig.from_params(params, now_s=1.0, boot_s=0.5)
    got = apply(cfg, ActuatorCommand(p, b), t)
    ref = apply_reference(cfg, ActuatorCommand(p, b), t)
    assert got.thrust_n == pytest.approx(ref.thrust_n, abs=1e-12)
    assert got.beta_rad == pytest.approx(ref.beta_rad, abs=1e-12)


def test_sincos_phase_origin_is_sim_flt_t0_and_the_round_trip_of_sim_params() -> None:
    """protocol.sim_params writes what the vehicle reads back as the same fault; SIM_FLT_T0 moves the
    sin^2/cos^2 phase origin (0 = the boot time)."""
    from protocol.faults import ActuatorFault
    from protocol.sim_params import clear_params, fault_params
    from vehicle_sim.model.faults import FaultConfig
    from vehicle_sim.model.params import ParamStore

    fault = ActuatorFault.sincos(0.9, 20.0)
    ps = ParamStore()
    for name, value in fault_params(fault, phase_origin_vehicle_s=7.5):
        ps.set(name, value)
    cfg = FaultConfig.from_params(ps, now_s=30.0, boot_s=2.0)
    assert cfg.fault.kind == fault.kind and cfg.fault.rates == fault.rates
    assert cfg.fault.half_period_s == 20.0 and cfg.fault.start_s == 30.0
    assert cfg.fault.phase_origin_s == 7.5
    assert cfg.rates(7.5 + 40.0) == pytest.approx((0.0, 0.9))  # sin^2(2 pi) = 0, cos^2(2 pi) = 1
    assert cfg.rates(7.5 + 30.0) == pytest.approx((0.9, 0.0))
    ps.set("SIM_FLT_T0", 0.0)
    assert FaultConfig.from_params(ps, now_s=30.0, boot_s=2.0).fault.phase_origin_s == 2.0
    for name, value in clear_params():
        ps.set(name, value)
    assert FaultConfig.from_params(ps).fault.kind == 0 and FaultConfig.from_params(ps).saturation is None


def test_timed_link_cut_starts_after_the_set_and_ends_by_itself() -> None:
    from vehicle_sim.model.vehicle import SimVehicle

    v = SimVehicle(1)
    for k in range(1, 11):
        v.step(k * 0.01, 0.01)
    v.set_param("SIM_LINK_CUT_S", 0.5, 0.105)
    assert not v.link_cut  # the PARAM_VALUE echo of the set still goes out
    events = []
    cut_steps = 0
    for k in range(11, 80):
        events += v.step(k * 0.01, 0.01)
        cut_steps += v.link_cut
    assert cut_steps == 50  # (0.105, 0.605]: the steps 0.11 .. 0.60
    assert not v.link_cut and v.params.get("SIM_LINK_CUT_S") == 0.0
    texts = [e.text for e in events if e.kind == "link_cut"]
    assert texts == ["SIM link cut for 0.5 s", "SIM link restored"]
