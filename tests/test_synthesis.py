"""Synthesis: repaired FRFTC LMI, Theorem 2 diagnosis, FLQR, observer, regulator equations, H-inf."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control.checks import DimensionError
from gcs.control.design.design_cache import default_design
from gcs.control.design.designs import FrftcDesign
from gcs.control.design.flqr import synthesize_flqr
from gcs.control.design.frftc_lmi import synthesize_frftc
from gcs.control.design.gain_bound import DEFAULT_GAIN_BOUND, GainBound
from gcs.control.design.hinf import hinf_norm
from gcs.control.design.luenberger import observer_gain
from gcs.control.design.paper_lmi import diagnose_paper_lmi
from gcs.control.design.regulator import leader_reference, regulator_equations, regulator_for_eigenvalue
from gcs.control.model import AssumptionError, Plant, exosystem, paper_plant
from gcs.control.paper import LAMBDA_INTERVAL
from gcs.control.topology import full, line
from protocol.faults import PAPER_INPUT_BOUNDS as INPUT_BOUNDS

PLANT = paper_plant()
BA = PLANT.B @ np.diag(INPUT_BOUNDS)  # rebuilt here, independent of model.fault_input_matrix


@pytest.fixture(scope="module")
def design() -> FrftcDesign:
    d, _ = default_design()
    return d


def _lmi(d: FrftcDesign, lam: float) -> np.ndarray:
    """The repaired LMI rebuilt here from the certificate (independent of the module's helper)."""
    A, B, C = PLANT.A, PLANT.B, PLANT.C
    Y, W, Yo, L = d.Y, d.W, d.Y_o, d.L
    AYl = A @ Y + lam * B @ W
    LC = L @ C
    Z = np.zeros
    M = np.block(
        [
            [AYl + AYl.T, -LC @ Yo, BA, Y @ C.T],
            [-Yo @ LC.T, (A - LC) @ Yo + Yo @ (A - LC).T, Z((4, 2)), Z((4, 2))],
            [BA.T, Z((2, 4)), -np.eye(2), Z((2, 2))],
            [C @ Y, Z((2, 4)), Z((2, 2)), -(d.gamma**2) * np.eye(2)],
        ]
    )
    assert np.allclose(M, M.T, atol=1e-9 * max(1.0, np.abs(M).max()))
    return M


def _hinf_hamiltonian(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> float:
    """Bisection on the Hamiltonian test (D = 0): gamma > ||G|| iff no imaginary-axis eigenvalue."""

    def below(g: float) -> bool:
        H = np.block([[A, B @ B.T / g**2], [-C.T @ C, -A.T]])
        ev = np.linalg.eigvals(H)
        return bool(np.min(np.abs(ev.real)) < 1e-7 * max(1.0, np.abs(ev).max()))

    lo, hi = 1e-6, 1.0
    while below(hi):
        hi *= 2.0
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if below(mid):
            lo = mid
        else:
            hi = mid
    return hi


# --- repaired FRFTC LMI ----------------------------------------------------------------------------
def test_default_design_is_optimal_and_certified(design: FrftcDesign) -> None:
    assert design.status == "optimal" and design.ok
    assert design.lambda_interval == LAMBDA_INTERVAL == (0.1, 5.5)
    assert design.gain_bound == DEFAULT_GAIN_BOUND and design.gain_bound.kind == "disk"
    assert design.K.shape == (2, 4) and np.all(np.isfinite(design.K))
    assert design.stats.solver == "CLARABEL" and design.stats.solve_time_s > 0
    assert all(e < -design.margin for e in design.lmi_max_eig)
    assert len(design.recheck) == 21 and design.recheck[0].lam == 0.1 and design.recheck[-1].lam == 5.5
    for t in (full(4), line(4)):
        for tt in [t] + [t.without(i) for i in range(1, 5)]:
            if tt.is_valid():
                assert design.covers(tt.eigenvalues()), tt.name
    assert not design.covers([0.05, 1.0]) and not design.covers([6.0])


def test_default_pole_range(design: FrftcDesign) -> None:
    b = design.gain_bound
    assert (b.center - b.radius, b.center + b.radius) == pytest.approx((0.1, 24.0))
    re = np.concatenate(
        [np.linalg.eigvals(PLANT.A + lam * PLANT.B @ design.K).real for lam in np.linspace(0.1, 5.5, 55)]
    )
    assert -24.0 < re.min() < -20.0 and -0.4 < re.max() < -0.2
    assert 20.0 < design.gamma < 60.0


def test_certificate_recheck_in_numpy(design: FrftcDesign) -> None:
    assert np.linalg.eigvalsh(design.Y)[0] > 0 and np.linalg.eigvalsh(design.Y_o)[0] >= 1e-3 * (1 - 1e-4)
    np.testing.assert_allclose(design.K @ design.Y, design.W, atol=1e-9 * np.abs(design.W).max())
    for lam, reported in zip((0.1, 5.5), design.lmi_max_eig, strict=True):
        e = np.linalg.eigvalsh(_lmi(design, lam))[-1]
        assert e < -design.margin
        assert e == pytest.approx(reported, rel=1e-6, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.1, 5.5))
def test_random_lambda_hurwitz_and_in_disk(lam: float) -> None:
    d, _ = default_design()
    poles = np.linalg.eigvals(PLANT.A + lam * PLANT.B @ d.K)
    c, r = d.gain_bound.center, d.gain_bound.radius
    assert np.max(poles.real) < -(c - r) * (1 - 1e-6)
    assert np.max(np.abs(poles + c)) < r
    # The LMI is affine in lam: negative at the ends => negative in between.
    assert np.linalg.eigvalsh(_lmi(d, lam))[-1] < 0
    # And the bounded real lemma bound holds at every lam.
    assert hinf_norm(PLANT.A + lam * PLANT.B @ d.K, BA, PLANT.C) <= d.gamma * (1 + 1e-6)


def test_gamma_bounds_sweep_norm_and_sweep_is_exact(design: FrftcDesign) -> None:
    norms = [r.hinf_norm for r in design.recheck]
    assert max(norms) <= design.gamma * (1 + 1e-3)
    # The bound is nearly tight at lam_lo (the weakest coupling dominates).
    assert max(norms) >= 0.5 * design.gamma
    for lam in (0.1, 1.0, 5.5):
        Acl = PLANT.A + lam * PLANT.B @ design.K
        ref = _hinf_hamiltonian(Acl, BA, PLANT.C)
        assert hinf_norm(Acl, BA, PLANT.C) == pytest.approx(ref, rel=1e-5)
        w = np.concatenate([[0.0], np.logspace(-4, 3, 20000)])
        brute = max(
            np.linalg.svd(PLANT.C @ np.linalg.solve(1j * wi * np.eye(4) - Acl, BA), compute_uv=False)[0]
            for wi in w
        )
        assert brute <= hinf_norm(Acl, BA, PLANT.C) * (1 + 1e-9)


def test_hinf_norm_known_systems() -> None:
    assert hinf_norm([[-1.0]], [[1.0]], [[1.0]]) == pytest.approx(1.0, rel=1e-9)
    z = 0.01  # sharp resonance: the peak 1/(2 z sqrt(1 - z^2)) needs the refinement
    A = np.array([[0.0, 1.0], [-1.0, -2 * z]])
    assert hinf_norm(A, [[0.0], [1.0]], [[1.0, 0.0]]) == pytest.approx(
        1 / (2 * z * math.sqrt(1 - z * z)), rel=1e-7
    )
    assert hinf_norm([[-1.0]], [[1.0]], [[1.0]], [[2.0]]) == pytest.approx(3.0, rel=1e-9)
    assert hinf_norm(PLANT.A, PLANT.B, PLANT.C) == math.inf
    with pytest.raises(DimensionError, match="C"):
        hinf_norm(np.eye(2) * -1, np.ones((2, 1)), np.ones((1, 3)))


def test_tighter_bound_costs_gamma_and_too_tight_is_infeasible() -> None:
    L = observer_gain(PLANT).L
    narrow = synthesize_frftc(PLANT, L, bound=GainBound.disk_from_rates(0.1, 12.0))
    assert narrow.ok and synthesize_frftc(PLANT, L).gamma < 0.5 * narrow.gamma
    tight = synthesize_frftc(PLANT, L, bound=GainBound.disk_from_rates(0.1, 8.0))
    assert tight.status != "optimal" and not tight.ok
    assert np.all(np.isnan(tight.K)) and tight.K.shape == (2, 4) and math.isnan(tight.gamma)
    js = tight.to_json()
    json.dumps(js, allow_nan=False)
    assert js["status"] == tight.status and js["K"][0][0] is None


def test_norm_bound() -> None:
    L = observer_gain(PLANT).L
    d = synthesize_frftc(PLANT, L, bound=GainBound.norm(2000.0))
    assert d.ok and np.linalg.norm(d.K, 2) <= 2000.0 * (1 + 1e-6)
    assert "||K||_2 <= 2000" in d.gain_bound.description()
    # B_a B_a' = diag(0, 0, 20.25, 1) must be dominated by lam_lo B W with Y >= I: small norms fail.
    assert synthesize_frftc(PLANT, L, bound=GainBound.norm(100.0)).status != "optimal"


def test_to_json(design: FrftcDesign) -> None:
    js = design.to_json()
    text = json.dumps(js, allow_nan=False)
    back = json.loads(text)
    assert np.array(back["K"]).shape == (2, 4)
    np.testing.assert_allclose(back["K"], design.K)
    assert back["lambda_interval"] == [0.1, 5.5] and back["status"] == "optimal"
    assert back["gamma"] == pytest.approx(design.gamma) and back["solve_time_s"] > 0
    assert back["gain_bound"]["kind"] == "disk" and "disk" in back["gain_bound"]["description"]
    assert len(back["recheck"]) == 21 and set(back["recheck"][0]) == {
        "lam",
        "lmi_max_eig",
        "max_real_pole",
        "hinf_norm",
    }


def test_bad_arguments() -> None:
    L = observer_gain(PLANT).L
    with pytest.raises(DimensionError, match=r"L: expected shape \(4, 2\)"):
        synthesize_frftc(PLANT, L.T)
    with pytest.raises(ValueError, match="lo must be > 0"):
        synthesize_frftc(PLANT, L, (0.0, 1.0))
    with pytest.raises(ValueError, match="must not exceed"):
        synthesize_frftc(PLANT, L, (2.0, 1.0))
    with pytest.raises(ValueError, match="eps_yo"):
        synthesize_frftc(PLANT, L, eps_yo=0.0)
    with pytest.raises(ValueError, match="grid"):
        synthesize_frftc(PLANT, L, grid=1)
    with pytest.raises(ValueError, match="center"):
        GainBound.disk(1.0, 2.0)
    with pytest.raises(ValueError, match="norm_max"):
        GainBound.norm(-1.0)


# --- Theorem 2 as printed --------------------------------------------------------------------------
def test_paper_lmi_is_infeasible_with_reason() -> None:
    L = observer_gain(PLANT).L
    diag = diagnose_paper_lmi(PLANT, L, line(4).eigenvalues())
    assert not diag.feasible and "infeasible" in diag.status
    assert diag.unmeasured_block == ((0.0, 0.0), (0.0101, 0.0))
    assert diag.xi2_eigs[-1] > 0
    for part in ("measures only x, z", "(v, psi_V) block", "whatever L is", "zero diagonal", "max eig(Xi2)"):
        assert part in diag.reason
    assert f"{diag.xi2_eigs[-1]:.4g}" in diag.reason


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=8, max_size=8))
def test_paper_lmi_infeasible_for_any_L(entries: list[float]) -> None:
    """Whatever L: diagnose_paper_lmi reports the (v, psi_V) block of A - LC as A's own, an Xi2 with a
    non-negative eigenvalue (interlacing with that block's symmetric part, eigenvalues +-0.0101), and
    no solution of (25)."""
    L = np.array(entries).reshape(4, 2)
    diag = diagnose_paper_lmi(PLANT, L, [0.12, 3.5])
    assert diag.unmeasured_block == ((0.0, 0.0), (0.0101, 0.0))
    ALC = PLANT.A - L @ PLANT.C
    np.testing.assert_allclose(diag.xi2_eigs, np.linalg.eigvalsh(ALC + ALC.T), rtol=1e-12, atol=1e-12)
    assert diag.xi2_eigs[-1] >= 0.0101 - 1e-12
    assert not diag.feasible and diag.status != "optimal"
    assert "cannot be negative definite" in diag.reason and "whatever L is" in diag.reason


def test_paper_lmi_feasible_when_everything_is_measured() -> None:
    # With C = I, L = A + I gives Xi2 = -2 I: the printed LMI can then be solved.
    P = Plant(PLANT.A, PLANT.B, np.eye(4), np.zeros((4, 2)))
    diag = diagnose_paper_lmi(P, PLANT.A + np.eye(4), [0.5, 2.0])
    assert diag.feasible and diag.status == "optimal" and "feasible" in diag.reason
    assert diag.unmeasured_block == ()


# --- FLQR ------------------------------------------------------------------------------------------
def _newton_kleinman(A: np.ndarray, B: np.ndarray, Qw: np.ndarray, Rinv: np.ndarray) -> np.ndarray:
    from scipy.signal import place_poles

    F = place_poles(A, B, [-1.0, -1.2, -1.4, -1.6]).gain_matrix  # u = -F x stabilizing start
    R = np.linalg.inv(Rinv)
    X = np.zeros_like(A)
    for _ in range(50):
        Ak = A - B @ F
        X = sla.solve_continuous_lyapunov(Ak.T, -(Qw + F.T @ R @ F))
        F = Rinv @ B.T @ X
    return X


def test_flqr_residual_and_cross_check() -> None:
    eps = float(line(4).eigenvalues()[0])
    f = synthesize_flqr(PLANT, eps)
    assert f.status == "optimal" and f.eps_min == eps
    A, B = PLANT.A, PLANT.B
    R = A.T @ f.Q + f.Q @ A - 2 * eps * f.Q @ B @ B.T @ f.Q + eps * np.eye(4)
    assert np.linalg.eigvalsh(R)[-1] < 0
    assert f.residual_max_eig == pytest.approx(-1e-6, rel=1e-3)
    np.testing.assert_allclose(f.K, -B.T @ f.Q)
    Qnk = _newton_kleinman(A, B, (eps + 1e-6) * np.eye(4), 2 * eps * np.eye(2))
    np.testing.assert_allclose(f.Q, Qnk, rtol=1e-7, atol=1e-9)
    # Hamiltonian stable subspace.
    H = np.block([[A, -2 * eps * B @ B.T], [-(eps + 1e-6) * np.eye(4), -A.T]])
    ev, V = np.linalg.eig(H)
    U = V[:, ev.real < 0]
    Qh = np.real(U[4:] @ np.linalg.inv(U[:4]))
    np.testing.assert_allclose(f.Q, Qh, rtol=1e-6, atol=1e-8)
    with pytest.raises(ValueError, match="eps_min"):
        synthesize_flqr(PLANT, 0.0)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.05, 2.0), st.floats(1.0, 50.0))
def test_flqr_hurwitz_above_eps(eps: float, factor: float) -> None:
    f = synthesize_flqr(PLANT, eps)
    assert f.residual_max_eig < 0
    for lam in (eps, eps * factor):
        assert np.max(np.linalg.eigvals(PLANT.A + lam * PLANT.B @ f.K).real) < 0


def test_frftc_is_stiffer_than_flqr_on_the_line_graph(design: FrftcDesign) -> None:
    f = synthesize_flqr(PLANT, float(line(4).eigenvalues()[0]))
    for lam in line(4).eigenvalues():
        h_fr = hinf_norm(PLANT.A + lam * PLANT.B @ design.K, BA, PLANT.C)
        h_lq = hinf_norm(PLANT.A + lam * PLANT.B @ f.K, BA, PLANT.C)
        assert h_fr < h_lq


# --- observer --------------------------------------------------------------------------------------
def test_observer_default_poles() -> None:
    o = observer_gain(PLANT)
    assert o.L.shape == (4, 2) and o.poles == (-3, -3.5, -4, -4.5)
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(PLANT.A - o.L @ PLANT.C).real), [-4.5, -4, -3.5, -3], atol=1e-8
    )


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(0.5, 10.0), min_size=2, max_size=2), st.floats(0.1, 3.0))
def test_observer_requested_poles(re: list[float], im: float) -> None:
    poles = [-re[0] + 1j * im, -re[0] - 1j * im, -re[1], -re[1] - 1.0]
    o = observer_gain(PLANT, poles)
    # Compare characteristic polynomials (sorting near-equal complex poles is ambiguous).
    got = np.poly(PLANT.A - o.L @ PLANT.C)
    want = np.real(np.poly(np.array(poles)))
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-7 * np.abs(want).max())


def test_observer_undetectable() -> None:
    P = Plant(PLANT.A, PLANT.B, np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]]), np.zeros((2, 2)))
    with pytest.raises(AssumptionError, match="not detectable"):
        observer_gain(P)
    with pytest.raises(DimensionError, match="poles"):
        observer_gain(PLANT, [-1.0, -2.0])


# --- regulator equations ---------------------------------------------------------------------------
def test_leader_circle() -> None:
    w = math.pi / 10
    sol = leader_reference(PLANT, w)
    np.testing.assert_allclose(sol.X[0:2], np.eye(2), atol=1e-12)
    assert sol.residual < 1e-12
    A1 = exosystem(w)
    np.testing.assert_allclose(sol.X @ A1, PLANT.A @ sol.X + PLANT.B @ sol.U, atol=1e-12)
    # x = R cos(wt): thrust U[0,0] = -m R w^2 / R = -10 w^2 per metre of radius.
    assert sol.U[0, 0] == pytest.approx(-10 * w * w)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.05, 2.0), st.lists(st.floats(-5, 5), min_size=8, max_size=8), st.floats(0.1, 5.5))
def test_regulator_random(w: float, e: list[float], lam: float) -> None:
    A1 = exosystem(w)
    E = np.array(e).reshape(4, 2)
    F = np.array([[1.0, 0.5], [-0.3, 2.0]])
    s = regulator_equations(PLANT, A1, E, F)
    np.testing.assert_allclose(s.X @ A1, PLANT.A @ s.X + PLANT.B @ s.U + E, atol=1e-9)
    np.testing.assert_allclose(PLANT.C @ s.X + F, 0.0, atol=1e-9)
    s27 = regulator_for_eigenvalue(PLANT, A1, E, lam)
    np.testing.assert_allclose(s27.X @ A1, PLANT.A @ s27.X + lam * PLANT.B @ s27.U + E, atol=1e-8)
    np.testing.assert_allclose(PLANT.C @ s27.X, 0.0, atol=1e-9)
    assert s27.residual < 1e-8


def test_regulator_unsolvable() -> None:
    # G(s) = s / (s + 1) has a zero at 0 = the eigenvalue of A1 = 0: a constant reference is unreachable.
    P = Plant(np.array([[-1.0]]), np.array([[1.0]]), np.array([[-1.0]]), np.array([[1.0]]))
    with pytest.raises(ValueError, match="no solution"):
        regulator_equations(P, np.zeros((1, 1)), np.zeros((1, 1)), -np.ones((1, 1)))
    with pytest.raises(DimensionError, match="E"):
        regulator_equations(PLANT, exosystem(1.0), np.zeros((3, 2)), np.zeros((2, 2)))
