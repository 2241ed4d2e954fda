"""The shared actuator fault models (Tables 1/2): one definition for simulator, vehicles and drills."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol.faults import (
    NO_FAULT,
    PAPER_INPUT_BOUNDS,
    ActuatorFault,
    FaultError,
    FaultKind,
    Saturation,
    actuate,
    additive_fault,
    apply_actuator,
    fault_rates,
)


def test_constant_fault_scales_command_after_start() -> None:
    f = ActuatorFault.constant(0.1, 0.2, start_s=20.0)
    assert np.allclose(actuate(f, [10.0, 0.5], 19.99), [10.0, 0.5])
    assert np.allclose(actuate(f, [10.0, 0.5], 20.0), [9.0, 0.4])


def test_sincos_profile_matches_table2() -> None:
    f = ActuatorFault.sincos(0.9, 20.0)
    t = np.array([0.0, 5.0, 10.0, 13.0])
    mu = fault_rates(f, t)
    assert mu.shape == (4, 2)
    assert np.allclose(mu[:, 0], 0.9 * np.sin(np.pi * t / 20.0) ** 2)
    assert np.allclose(mu[:, 1], 0.9 * np.cos(np.pi * t / 20.0) ** 2)


def test_failure_zeroes_output_and_saturation_clips_first() -> None:
    assert np.allclose(actuate(ActuatorFault.failure(), [30.0, -0.7], 1.0), 0.0)
    sat = Saturation()
    out = apply_actuator([100.0, -3.0], [0.5, 0.0], sat)
    assert np.allclose(out, [22.5, -1.0])  # clip to 45 N then half efficiency


def test_no_fault_is_identity() -> None:
    assert np.allclose(actuate(NO_FAULT, [12.0, 0.3], 100.0), [12.0, 0.3])
    # the integers are the vehicles' SIM_FLT_TYPE values, a wire contract
    assert {k.name: int(k) for k in FaultKind} == {"NONE": 0, "CONSTANT": 1, "SINCOS": 2, "FAILURE": 3}


@pytest.mark.parametrize("rates", [(1.5, 0.0), (0.0, -0.1), (math.nan, 0.0)])
def test_rates_out_of_range_rejected(rates: tuple[float, float]) -> None:
    with pytest.raises(FaultError, match="mu_"):
        ActuatorFault(FaultKind.CONSTANT, rates)


def test_bad_saturation_rejected() -> None:
    with pytest.raises(FaultError, match="lower bound"):
        Saturation((10.0, -1.0), (5.0, 1.0))


@given(
    mu_p=st.floats(0.0, 1.0),
    mu_b=st.floats(0.0, 1.0),
    p=st.floats(-200.0, 200.0),
    b=st.floats(-5.0, 5.0),
)
def test_faulty_saturated_actuator_stays_in_range_and_additive_bound(
    mu_p: float, mu_b: float, p: float, b: float
) -> None:
    sat = Saturation()
    u_cmd = np.array([p, b])
    out = apply_actuator(u_cmd, [mu_p, mu_b], sat)
    assert np.all(out <= np.asarray(sat.hi) + 1e-12)
    assert np.all(out >= np.asarray(sat.lo) - 1e-12)
    # Inside the range, the additive fault of eq. (8) is omega_a = -mu u / bound, so |omega_a| <= 1.
    bounds = np.asarray(PAPER_INPUT_BOUNDS)
    if np.all(np.abs(u_cmd) <= bounds):
        w = additive_fault(u_cmd, out, bounds)
        np.testing.assert_allclose(w, -np.array([mu_p, mu_b]) * u_cmd / bounds, atol=1e-12)
        assert np.all(np.abs(w) <= 1.0 + 1e-12)
