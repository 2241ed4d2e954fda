"""vehicle_sim.model.dynamics: eq. (2) point-mass model, RK4, linearization vs. eq. (3) / (38)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle_sim.model.dynamics import (
    ActuatorCommand,
    AirframeParams,
    PlaneState,
    analytic_jacobians,
    derivatives,
    linearize,
    step,
)

AF = AirframeParams()
V0 = 10.0 * math.pi
P0 = 10.0
OP = PlaneState(0.0, 0.0, 100.0, V0, 0.0)
U0 = ActuatorCommand(P0, 0.0)


def _fly(state: PlaneState, cmd: ActuatorCommand, seconds: float, dt: float = 0.01,
         af: AirframeParams = AF) -> PlaneState:
    for _ in range(round(seconds / dt)):
        state = step(state, cmd, dt, af)
    return state


def test_drag_coefficient_makes_operating_point_an_equilibrium() -> None:
    assert AF.drag_coeff_kg_per_m == pytest.approx(P0 / V0**2)
    assert AF.drag_coeff_kg_per_m == pytest.approx(0.0101, abs=5e-5)  # the 0.0101 printed in (38)
    assert np.allclose(derivatives(OP, U0, AF), [V0, 0.0, 0.0, 0.0], atol=1e-12)


@settings(max_examples=10, deadline=None)
@given(st.floats(-math.pi, math.pi))
def test_equilibrium_holds_for_60_s(psi: float) -> None:
    s0 = PlaneState(5.0, -3.0, 100.0, V0, psi)
    s = _fly(s0, U0, 60.0)
    assert abs(s.speed_mps - V0) <= 1e-6 * V0
    assert abs(math.remainder(s.psi_v_rad - psi, 2 * math.pi)) <= 1e-9
    dist = V0 * 60.0
    assert s.north_m == pytest.approx(5.0 + dist * math.cos(psi), rel=1e-6, abs=1e-6 * dist)
    assert s.east_m == pytest.approx(-3.0 - dist * math.sin(psi), rel=1e-6, abs=1e-6 * dist)
    assert s.alt_m == 100.0


@pytest.mark.parametrize(
    ("state", "cmd"),
    [
        (OP, U0),
        (PlaneState(10.0, 20.0, 50.0, 25.0, 0.7), ActuatorCommand(30.0, 0.4)),
        (PlaneState(0.0, 0.0, 50.0, 40.0, -2.5), ActuatorCommand(5.0, -0.9)),
    ],
)
def test_linearization_matches_analytic_jacobians(state: PlaneState, cmd: ActuatorCommand) -> None:
    af = AirframeParams(sideslip_drag_n_per_rad2=3.0)
    a_num, b_num = linearize(af, state, cmd)
    a_an, b_an = analytic_jacobians(af, state, cmd)
    assert np.allclose(a_num, a_an, rtol=1e-6, atol=1e-8)
    assert np.allclose(b_num, b_an, rtol=1e-6, atol=1e-8)


def _linear_prediction(a: np.ndarray, b: np.ndarray, dx0: np.ndarray, du: np.ndarray, t: float) -> np.ndarray:
    # exact ZOH solution of dx' = A dx + B du via the augmented matrix exponential
    m = np.zeros((6, 6))
    m[:4, :4] = a
    m[:4, 4:] = b
    e = scipy.linalg.expm(m * t)
    return e[:4, :4] @ dx0 + e[:4, 4:] @ du


@pytest.mark.parametrize("psi0", [0.0, 1.0])
def test_small_deviations_follow_the_linear_model(psi0: float) -> None:
    """Deviation from the (moving) operating point over 1 s: nonlinear vs linear, error is O(delta^2)."""
    op = PlaneState(0.0, 0.0, 100.0, V0, psi0)
    a, b = linearize(AF, op, U0)
    direction = np.array([2.0, -1.0, 0.5, 0.02])
    du_dir = np.array([1.0, 0.01])
    errors = []
    for scale in (1.0, 0.5):
        dx0 = scale * direction
        du = scale * du_dir
        nominal = _fly(op, U0, 1.0)
        s0 = PlaneState.from_array(op.as_array() + dx0, 100.0)
        pert = _fly(s0, ActuatorCommand.from_array(U0.as_array() + du), 1.0)
        dev_nl = pert.as_array() - nominal.as_array()
        dev_nl[3] = math.remainder(dev_nl[3], 2 * math.pi)
        dev_lin = _linear_prediction(a, b, dx0, du, 1.0)
        err = float(np.linalg.norm(dev_nl - dev_lin))
        assert err < 0.02 * float(np.linalg.norm(dev_lin))
        errors.append(err)
    # second-order remainder: halving the deviation divides the error by ~4
    assert 3.0 < errors[0] / errors[1] < 5.0


def test_linearization_vs_paper_eq3_and_38() -> None:
    """Our A, B at the paper's operating point x0 = [0, 0, 10 pi, 0], u0 = [10, 0], and eq. (3) / (38).

    Eq. (3) rows 1-2 (kinematics) are reproduced exactly at any psi_V: [cos psi, -V sin psi] and
    [-sin psi, -V cos psi]. Row 4 of eq. (3) is d psi_V'/dV = (-P beta + Z_B)/(m V^2) and
    d psi_V'/d beta = P/(m V) for a model without side force (Z_B = 0): we reproduce both with
    Y_beta = 0. Differences with the printed numerical (38):

    * A[1,3] = -V cos(0) = -31.42 here (eq. 3); (38) prints +3.1416 (= pi, neither -V nor V: a
      typo or a different scaling; the sign follows z' = -V sin psi_V of eq. 2).
    * A[3,2] = -(P + Y_beta) beta / (m V^2) = 0 at beta = 0; (38) prints 0.0101 = P0 / (m V0^2), i.e.
      the expression evaluated without the factor beta (it should vanish at beta = 0).
    * A[2,2] = -2 c_D V0 / m = -0.0637 here (the drag X = c_D V^2 that makes u0 an equilibrium);
      eq. (3) and (38) drop the drag derivative (0).
    * B[3,1] = (P0 + Y_beta)/(m V0) = 0.318 here with Y_beta = 90 N/rad (0.0318 = P0/(m V0) per eq. 3
      without side force); (38) prints 1, which would need P0 + Y_beta = m V0 = 314 N.
    * A[0,2] = 1 and B[2,0] = 1/m = 0.1 agree with (38).
    """
    a, b = linearize(AF, OP, U0)
    assert a[0, 2] == pytest.approx(1.0) and b[2, 0] == pytest.approx(0.1)
    assert a[1, 3] == pytest.approx(-V0, rel=1e-6)
    assert a[3, 2] == pytest.approx(0.0, abs=1e-9)
    assert a[2, 2] == pytest.approx(-2.0 * P0 / (V0 * 10.0), rel=1e-6)
    assert b[3, 1] == pytest.approx((P0 + AF.side_force_n_per_rad) / (10.0 * V0), rel=1e-6)
    paper_a = np.array([[0, 0, 1, 0], [0, 0, 0, 3.1416], [0, 0, 0, 0], [0, 0, 0.0101, 0]])
    paper_b = np.array([[0, 0], [0, 0], [0.1, 0], [0, 1]])
    differs_a = {tuple(ij) for ij in np.argwhere(~np.isclose(a, paper_a, atol=1e-3))}
    differs_b = {tuple(ij) for ij in np.argwhere(~np.isclose(b, paper_b, atol=1e-3))}
    assert differs_a == {(1, 3), (2, 2), (3, 2)}
    assert differs_b == {(3, 1)}

    # eq. (3) with its own (side-force-free) closure, at a general point
    no_side = AirframeParams(side_force_n_per_rad=0.0)
    s = PlaneState(0.0, 0.0, 100.0, 28.0, 0.8)
    u = ActuatorCommand(12.0, 0.3)
    a3, b3 = linearize(no_side, s, u)
    m, v, psi, p, beta = 10.0, 28.0, 0.8, 12.0, 0.3
    assert np.allclose(a3[0], [0, 0, math.cos(psi), -v * math.sin(psi)])
    assert np.allclose(a3[1], [0, 0, -math.sin(psi), -v * math.cos(psi)])
    assert a3[3, 2] == pytest.approx((-p * beta) / (m * v * v), rel=1e-6)
    assert b3[3, 1] == pytest.approx(p / (m * v), rel=1e-6)
    assert b3[2, 0] == pytest.approx(1.0 / m)


def test_paper_circle_needs_half_a_radian_of_sideslip() -> None:
    beta = AF.turn_beta_rad(V0, 200.0, P0)
    assert 0.45 < beta < 0.55 and beta < 1.0  # inside the +-1 rad saturation of Table 2


@pytest.mark.parametrize("beta", [0.49348, -0.3, 0.9])
def test_turn_with_constant_beta_has_predicted_radius(beta: float) -> None:
    radius = AF.mass_kg * V0**2 / ((P0 + AF.side_force_n_per_rad) * abs(beta))
    # positive beta: psi_V increases = yaw decreases = left turn; northbound, the centre is west
    centre = np.array([0.0, -radius if beta > 0 else radius])
    s = OP
    period = 2.0 * math.pi * radius / V0
    dists = []
    for _ in range(round(period / 0.01)):
        s = step(s, ActuatorCommand(P0, beta), 0.01)
        dists.append(math.hypot(s.north_m - centre[0], s.east_m - centre[1]))
    assert max(abs(d - radius) for d in dists) < 1e-3 * radius
    assert s.speed_mps == pytest.approx(V0)
    assert math.hypot(s.north_m, s.east_m) < 0.01 * radius  # back at the start after one period
    if abs(beta - 0.49348) < 1e-6:
        assert radius == pytest.approx(200.0, abs=0.01)


def test_zero_thrust_speed_decay_is_analytic() -> None:
    """m V' = -c_D V^2  =>  V(t) = V0 / (1 + c_D V0 t / m)."""
    s = _fly(OP, ActuatorCommand(0.0, 0.0), 30.0)
    expected = V0 / (1.0 + AF.drag_coeff_kg_per_m * V0 * 30.0 / AF.mass_kg)
    assert s.speed_mps == pytest.approx(expected, rel=1e-6)


def test_thrust_sets_equilibrium_speed() -> None:
    s = _fly(OP, ActuatorCommand(5.0, 0.0), 200.0, dt=0.05)
    assert s.speed_mps == pytest.approx(V0 * math.sqrt(0.5), rel=1e-3)
    assert AF.equilibrium_speed_mps(5.0) == pytest.approx(V0 * math.sqrt(0.5))


def test_speed_guard_no_division_by_zero() -> None:
    s = PlaneState(0.0, 0.0, 100.0, 0.0, 0.0)
    d = derivatives(s, ActuatorCommand(0.0, 1.0))
    assert np.all(np.isfinite(d))
    s2 = step(s, ActuatorCommand(-45.0, 1.0), 0.1)
    assert s2.speed_mps >= 0.0 and math.isfinite(s2.psi_v_rad)


def test_state_helpers() -> None:
    s = PlaneState.from_ned(10.0, 20.0, 80.0, 30.0, math.radians(90.0))
    assert s.psi_v_rad == pytest.approx(-math.pi / 2)
    assert s.yaw_ned_rad == pytest.approx(math.pi / 2)
    assert s.heading_deg == pytest.approx(90.0)
    vn, ve, vd = s.vel_ned_mps
    assert (vn, ve, vd) == pytest.approx((0.0, 30.0, 0.0), abs=1e-12)
    assert s.pos_ned_m == (10.0, 20.0, -80.0)
    assert PlaneState.from_array(s.as_array(), s.alt_m) == s
    assert ActuatorCommand.from_array(ActuatorCommand(3.0, 0.1).as_array()) == ActuatorCommand(3.0, 0.1)
    assert PlaneState(0, 0, 0, 10.0, -0.1).heading_deg == pytest.approx(math.degrees(0.1))
    assert PlaneState(0, 0, 0, 10.0, 0.1).heading_deg == pytest.approx(360.0 - math.degrees(0.1))


def test_invalid_inputs() -> None:
    with pytest.raises(ValueError):
        step(OP, U0, -0.1)
    with pytest.raises(ValueError):
        AirframeParams(mass_kg=0.0)
    assert step(OP, U0, 0.0) is OP


def _rk4_arrays(state: PlaneState, cmd: ActuatorCommand, dt: float) -> np.ndarray:
    """Classic RK4 on derivatives() with numpy arrays: the reference for the float fast path."""
    def f(x: np.ndarray) -> np.ndarray:
        return derivatives(PlaneState.from_array(x, state.alt_m), cmd, AF)

    x = state.as_array()
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(0.0, 80.0), st.floats(-math.pi, math.pi),
    st.floats(0.0, 45.0), st.floats(-1.0, 1.0), st.floats(1e-4, 0.05),
)
def test_float_rk4_matches_array_rk4(n: float, e: float, v: float, psi: float, p: float, b: float,
                                     dt: float) -> None:
    s0 = PlaneState(n, e, 100.0, v, psi)
    u = ActuatorCommand(p, b)
    ref = _rk4_arrays(s0, u, dt)
    got = step(s0, u, dt, AF)
    assert got.north_m == pytest.approx(ref[0], abs=1e-9)
    assert got.east_m == pytest.approx(ref[1], abs=1e-9)
    assert got.speed_mps == pytest.approx(max(ref[2], 0.0), abs=1e-9)
    assert math.remainder(got.psi_v_rad - ref[3], 2.0 * math.pi) == pytest.approx(0.0, abs=1e-9)
