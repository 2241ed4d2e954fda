"""Plant model (38), eq. (3), shape checks and Assumption 1."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control import paper
from gcs.control.checks import DimensionError, check_matrix, check_square
from gcs.control.model import (
    AssumptionError,
    OperatingPoint,
    Plant,
    check_assumption1,
    exosystem,
    fault_input_matrix,
    linearize,
    paper_plant,
)
from gcs.scenario.config import ControlConfig, FaultConfig
from protocol import faults
from protocol.faults import PAPER_INPUT_BOUNDS as INPUT_BOUNDS


def test_paper_plant_numbers() -> None:
    P = paper_plant()
    assert (P.n, P.m, P.p) == (4, 2, 2)
    assert P.A[0, 2] == 1.0 and P.A[1, 3] == 3.1416 and P.A[3, 2] == 0.0101
    assert np.count_nonzero(P.A) == 3
    np.testing.assert_array_equal(P.B, [[0, 0], [0, 0], [0.1, 0], [0, 1]])
    np.testing.assert_array_equal(P.C, [[1, 0, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_array_equal(P.D, np.zeros((2, 2)))
    np.testing.assert_array_equal(INPUT_BOUNDS, [45.0, 1.0])
    # B_a = B D_a: the fault enters the speed channel scaled by 45 N and the heading one by 1 rad
    np.testing.assert_array_equal(fault_input_matrix(P), [[0, 0], [0, 0], [4.5, 0], [0, 1]])
    with pytest.raises(DimensionError, match="m = 1"):
        fault_input_matrix(Plant(np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1))))


def test_paper_constants_have_one_source() -> None:
    """The saturation range of the fault models (protocol, shared with the vehicles), the D_a of the
    design and the scenario defaults are one definition; the trim point defaults come from it too."""
    assert faults.Saturation() == faults.Saturation.symmetric(*INPUT_BOUNDS)
    assert FaultConfig().saturation_hi == INPUT_BOUNDS
    assert FaultConfig().saturation_lo == tuple(-b for b in INPUT_BOUNDS)
    assert ControlConfig().lambda_interval == paper.LAMBDA_INTERVAL == (0.1, 5.5)
    op = OperatingPoint()
    assert (op.mass_kg, op.speed_mps, op.thrust_n) == (10.0, 10.0 * math.pi, 10.0)


def test_plant_is_read_only() -> None:
    P = paper_plant()
    with pytest.raises(ValueError):
        P.A[0, 0] = 1.0
    with pytest.raises(AttributeError):
        P.A = np.zeros((4, 4))  # type: ignore[misc]
    assert paper_plant() == P
    assert linearize(OperatingPoint()) != P


@pytest.mark.parametrize(
    ("kwargs", "name", "expected"),
    [
        ({"B": np.zeros((3, 2))}, "B", "(4, 2)"),
        ({"C": np.zeros((2, 3))}, "C", "(2, 4)"),
        ({"D": np.zeros((2, 3))}, "D", "(2, 2)"),
        ({"A": np.zeros((4, 3))}, "A", "square"),
    ],
)
def test_plant_shape_errors_name_the_argument(kwargs: dict, name: str, expected: str) -> None:
    P = paper_plant()
    args = {"A": P.A, "B": P.B, "C": P.C, "D": P.D, **kwargs}
    with pytest.raises(DimensionError) as ei:
        Plant(**args)
    msg = str(ei.value)
    assert msg.startswith(name + ":") and expected in msg


def test_check_matrix_messages() -> None:
    with pytest.raises(DimensionError, match=r"K: expected shape \(2, 4\), got \(4, 2\)"):
        check_matrix("K", np.zeros((4, 2)), (2, 4))
    with pytest.raises(DimensionError, match="finite"):
        check_matrix("L", [[np.nan]], (1, 1))
    with pytest.raises(DimensionError, match="Q"):
        check_matrix("Q", "abc", (1, 1))
    assert isinstance(DimensionError("x"), ValueError) and isinstance(AssumptionError("x"), ValueError)
    out = check_matrix("M", [[1, 2]], (1, 2))
    assert out.dtype == float and out.shape == (1, 2)
    src = np.ones((3, 2))
    got = check_matrix("B", src, (3, None))  # a free dimension takes any size
    assert got.shape == (3, 2) and got is not src
    got[0, 0] = 5.0
    assert src[0, 0] == 1.0  # a copy: checking never aliases the caller's array
    with pytest.raises(DimensionError, match=r"B: expected shape \(4, 2\), got \(3, 2\)"):
        check_matrix("B", src, (4, None))
    with pytest.raises(DimensionError, match=r"v: expected shape \(\?, 2\), got \(2,\)"):
        check_matrix("v", [1.0, 2.0], (None, 2))
    with pytest.raises(DimensionError, match=r"A: expected a square matrix, got shape \(2, 3\)"):
        check_square("A", np.zeros((2, 3)))


def test_linearize_at_paper_point() -> None:
    op = OperatingPoint()
    P = linearize(op)
    V = 10 * math.pi
    assert P.A[0, 2] == pytest.approx(1.0) and P.A[0, 3] == pytest.approx(0.0)
    assert P.A[1, 3] == pytest.approx(-V) and P.A[1, 3] == pytest.approx(-31.4159, abs=1e-3)
    assert P.B[2, 0] == pytest.approx(0.1)
    assert P.B[3, 1] == pytest.approx(10 / (10 * V)) and P.B[3, 1] == pytest.approx(0.0318, abs=1e-4)
    assert P.A[3, 2] == 0.0
    # The side force that reproduces (38)'s A[3,2] = 0.0101.
    Z = 0.0101 * op.mass_kg * V**2
    assert pytest.approx(99.7, abs=0.1) == Z
    assert linearize(OperatingPoint(side_force_n=Z)).A[3, 2] == pytest.approx(0.0101)
    check_assumption1(P)


def test_linearize_heading_and_sideslip() -> None:
    op = OperatingPoint(psi_v_rad=math.pi / 2, beta_rad=0.2, thrust_n=20.0, side_force_n=5.0, mass_kg=2.0)
    P = linearize(op)
    V = op.speed_mps
    assert P.A[0, 2] == pytest.approx(0.0, abs=1e-12) and P.A[0, 3] == pytest.approx(-V)
    assert P.A[1, 2] == pytest.approx(-1.0) and P.A[1, 3] == pytest.approx(0.0, abs=1e-9)
    assert P.A[3, 2] == pytest.approx((-20 * 0.2 + 5.0) / (2 * V**2))
    assert P.B[3, 0] == pytest.approx(0.1) and P.B[3, 1] == pytest.approx(20 / (2 * V))
    with pytest.raises(ValueError, match="speed_mps"):
        OperatingPoint(speed_mps=0.0)


def test_assumption1_passes_for_38() -> None:
    check_assumption1(paper_plant())


def test_assumption1_uncontrollable() -> None:
    P = paper_plant()
    B = np.array([[0, 0], [0, 0], [0.1, 0], [0, 0]])  # no sideslip channel: psi_V, z unreachable
    with pytest.raises(AssumptionError) as ei:
        check_assumption1(Plant(P.A, B, P.C, P.D))
    msg = str(ei.value)
    assert "(A,B) not controllable" in msg and "B not full column rank" in msg
    assert "detectable" not in msg


def test_assumption1_rank_deficient_b_only() -> None:
    A = np.zeros((2, 2))
    B = np.array([[1.0, 2.0], [0.0, 0.0]])
    with pytest.raises(AssumptionError, match="B not full column rank"):
        check_assumption1(Plant(A, B, np.eye(2), np.zeros((2, 2))))


def test_assumption1_undetectable() -> None:
    P = paper_plant()
    C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])  # z and psi_V (integrator chain) unseen
    with pytest.raises(AssumptionError) as ei:
        check_assumption1(Plant(P.A, P.B, C, P.D))
    msg = str(ei.value)
    assert "(A,C) not detectable" in msg and "controllable" not in msg.replace("not detectable", "")


def test_assumption1_stable_unobservable_mode_is_detectable() -> None:
    A = np.diag([-1.0, 0.0])
    B = np.eye(2)
    C = np.array([[0.0, 1.0]])
    check_assumption1(Plant(A, B, C, np.zeros((1, 2))))
    with pytest.raises(AssumptionError, match="not detectable"):
        check_assumption1(Plant(np.diag([1.0, 0.0]), B, C, np.zeros((1, 2))))


@settings(max_examples=30, deadline=None)
@given(st.floats(-5.0, 5.0, allow_nan=False))
def test_exosystem_is_a_rotation_generator(w: float) -> None:
    A1 = exosystem(w)
    assert A1.shape == (2, 2)
    np.testing.assert_allclose(A1 + A1.T, 0.0)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A1).imag), [-abs(w), abs(w)], atol=1e-12)
