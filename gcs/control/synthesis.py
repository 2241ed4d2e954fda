"""Gain synthesis: the repaired FRFTC LMI (Theorem 2), the FLQR baseline, the Luenberger gain,
regulator equations (10)/(27) and an H-infinity norm by frequency sweep.

Sign convention (the paper's): the consensus law is ``u = (H (x) K) Phi``, so each modal subsystem is
``A + lam B K`` with ``lam`` an eigenvalue of H; a stabilizing K is "negative" (e.g. FLQR's
``K = -B^T Q``).

The repaired LMI (see DESIGN.md, "The math"). With the Lyapunov matrix ``diag(P, P_o)`` on the
composite state ``(eta, delta)`` of (29) and the congruence ``diag(Y, Y_o) = diag(P, P_o)^-1``::

    [[AY + YA' + lam(BW + W'B'),  -LC Y_o,                   B_a,  (CY)'    ],
     [*,                           (A-LC)Y_o + Y_o(A-LC)',    0,    0        ],
     [*,                           *,                         -I,   0        ],
     [*,                           *,                         *,    -g^2 I   ]]  <  0

which is linear in (Y, W, Y_o, g^2) and affine in lam: it holds on all of [lam_lo, lam_hi] once it
holds at both ends (convex combination of the two matrices). ``K = W Y^-1``; the bounded real lemma
then gives ``||C (sI - A - lam B K)^-1 B_a||_inf < g`` for every such lam (the observer error is not
driven by the fault, so the composite system has the same norm).

Pure: numpy, scipy, cvxpy (and the standard library).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import cvxpy as cp
import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize_scalar
from scipy.signal import place_poles

from gcs.control.model import (
    INPUT_BOUNDS,
    AssumptionError,
    DimensionError,
    Plant,
    check_assumption1,
    check_matrix,
    exosystem,
    paper_plant,
    undetectable_modes,
)

__all__ = [
    "DEFAULT_GAIN_BOUND",
    "DEFAULT_OBSERVER_POLES",
    "HINF_RTOL",
    "LMI_MARGIN",
    "SOLVER",
    "SOLVER_TOL",
    "FlqrDesign",
    "FrftcDesign",
    "GainBound",
    "ObserverDesign",
    "PaperLmiDiagnosis",
    "RecheckPoint",
    "RegulatorSolution",
    "SolverStats",
    "default_design",
    "diagnose_paper_lmi",
    "frftc_lmi_matrix",
    "hinf_norm",
    "leader_reference",
    "observer_gain",
    "regulator_equations",
    "regulator_for_eigenvalue",
    "synthesize_flqr",
    "synthesize_frftc",
]

# --- solver configuration --------------------------------------------------------------------------
SOLVER = "CLARABEL"
# Clarabel's primal/dual feasibility and duality-gap tolerances (absolute and relative).
SOLVER_TOL = 1e-8
# Strictness margin of every "< 0" LMI. It has to dominate what the solver may violate (SOLVER_TOL,
# scaled by the data, entries up to ~1e2 here), hence 1e3 x. The solver is asked for 2 x margin so
# that the certificate, recomputed in numpy, still clears -margin.
LMI_MARGIN = 1e3 * SOLVER_TOL
_SOLVER_OPTS: dict[str, Any] = {
    "tol_gap_abs": SOLVER_TOL,
    "tol_gap_rel": SOLVER_TOL,
    "tol_feas": SOLVER_TOL,
    "max_iter": 200,
}
# Relative tolerance of "sweep H-inf norm <= gamma" (the sweep is exact to ~1e-6; the LMI bound is
# strict, so any excess is a real failure).
HINF_RTOL = 1e-3

_STATE_NAMES_38 = ("x", "z", "v", "psi_V")


# --- result types ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SolverStats:
    """What the conic solver reported. ``setup_time_s``: cvxpy's parameter mapping + interface."""

    solver: str
    status: str
    solve_time_s: float
    setup_time_s: float
    iterations: int | None

    def to_json(self) -> dict[str, Any]:
        return {
            "solver": self.solver,
            "status": self.status,
            "solve_time_s": self.solve_time_s,
            "setup_time_s": self.setup_time_s,
            "iterations": self.iterations,
        }


@dataclass(frozen=True)
class GainBound:
    """Regularization of the gain, without which gamma -> 0 while |K| -> inf.

    ``"disk"``: every eigenvalue of ``A + lam B K`` (lam in the interval) lies in the open disk
    ``|s + center| < radius`` (Chilali-Gahinet LMI region ``[[-r Y, c Y + AY + lam BW], [*, -r Y]] < 0``
    with the same Y). ``center - radius > 0`` is a guaranteed decay rate (1/s) and
    ``center + radius`` caps the fastest pole (rad/s), i.e. the bandwidth.
    ``"norm"``: ``||W||_2 <= norm_max`` and ``Y >= I``, hence ``||K||_2 <= norm_max``.
    Unused fields are 0.
    """

    kind: Literal["disk", "norm"]
    center: float = 0.0
    radius: float = 0.0
    norm_max: float = 0.0

    def __post_init__(self) -> None:
        if self.kind == "disk":
            if not (math.isfinite(self.center) and math.isfinite(self.radius) and self.radius > 0.0):
                raise ValueError(f"disk bound: radius must be positive and finite, got {self.radius}")
            if not self.center > self.radius:
                raise ValueError(
                    f"disk bound: center ({self.center}) must exceed radius ({self.radius}) "
                    "so that the disk lies in the open left half-plane"
                )
        elif self.kind == "norm":
            if not (math.isfinite(self.norm_max) and self.norm_max > 0.0):
                raise ValueError(f"norm bound: norm_max must be positive and finite, got {self.norm_max}")
        else:
            raise ValueError(f"gain bound kind must be 'disk' or 'norm', got {self.kind!r}")

    @classmethod
    def disk(cls, center: float, radius: float) -> GainBound:
        return cls("disk", center=float(center), radius=float(radius))

    @classmethod
    def disk_from_rates(cls, decay_rate_s: float, max_rate_s: float) -> GainBound:
        """Disk whose real-axis span is ``[-max_rate, -decay_rate]`` (1/s)."""
        return cls.disk((max_rate_s + decay_rate_s) / 2.0, (max_rate_s - decay_rate_s) / 2.0)

    @classmethod
    def norm(cls, norm_max: float) -> GainBound:
        return cls("norm", norm_max=float(norm_max))

    def description(self) -> str:
        if self.kind == "disk":
            return (
                f"poles of A + lam B K in the disk |s + {self.center:g}| < {self.radius:g} "
                f"(decay rate > {self.center - self.radius:g} 1/s, |s| < {self.center + self.radius:g} rad/s)"
            )
        return f"||K||_2 <= {self.norm_max:g} (||W||_2 <= {self.norm_max:g}, Y >= I)"

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "center": self.center,
            "radius": self.radius,
            "norm_max": self.norm_max,
            "description": self.description(),
        }


# Default: disk with real-axis span [-24, -0.1] 1/s (center 12.05, radius 11.95).
# Why a disk: it caps the bandwidth (fastest pole 24 rad/s, reached only at lam_hi = 5.5; ~4 rad/s at
# the leader's lam = 1), well below the 50 Hz tick's Nyquist rate (157 rad/s), and guarantees a decay
# margin for every lam in the interval; a norm bound (||W|| <= k, Y >= I) is scale-dependent and here
# needs ||K|| ~ 1e3 to be feasible at all, with no handle on the poles.
# Why these numbers: each axis of (38) is a double integrator whose loop gain scales with lam, and
# lam_hi / lam_lo = 55. The sum of a pole pair grows ~lam, so a decay ~0.2 at lam_lo forces ~ -24 at
# lam_hi: [-8, -0.2] is infeasible (cap 8 is infeasible even with decay 0.1). Minimizing gamma drives
# the gain to the disk's edge; the achieved poles span Re [-24.0, -0.22] over [0.1, 5.5] (the 0.1
# guarantee is not tight), i.e. the same bandwidth as the FLQR baseline (its fast pole is -23 at
# lam = 5.5). Cap 12 gave gamma 188 and lost to FLQR in the z channel (offline sim, Table 3 row 1&6);
# cap 24 gives gamma ~36 and a lower ACE than FLQR in every Table 3 row of the offline simulator.
DEFAULT_GAIN_BOUND = GainBound.disk_from_rates(decay_rate_s=0.1, max_rate_s=24.0)

# Luenberger poles (1/s). The estimate feeds the consensus law, so the estimation error must die well
# before the formation's dominant (slowest) modes, Re ~ -0.22..-0.35 for every lam: 3..4.5 1/s is
# ~10x faster, and about as fast as the fast pair at the leader's lam = 1 (~ -4.1). Faster poles only
# enlarge L, hence the -LC coupling in the LMI and the measurement-noise gain; distinct values
# because place_poles allows a multiplicity of at most rank(C) = 2.
DEFAULT_OBSERVER_POLES: tuple[float, ...] = (-3.0, -3.5, -4.0, -4.5)


@dataclass(frozen=True)
class RecheckPoint:
    """A posteriori check at one lam: LMI max eigenvalue (numpy), max Re pole, sweep H-inf norm."""

    lam: float
    lmi_max_eig: float
    max_real_pole: float
    hinf_norm: float

    def to_json(self) -> dict[str, Any]:
        return {
            "lam": self.lam,
            "lmi_max_eig": _finite_or_none(self.lmi_max_eig),
            "max_real_pole": _finite_or_none(self.max_real_pole),
            "hinf_norm": _finite_or_none(self.hinf_norm),
        }


@dataclass(frozen=True, eq=False)
class FrftcDesign:
    """Result of :func:`synthesize_frftc`. Only ``status == "optimal"`` counts; then check :attr:`ok`.

    ``gamma``: certified bound on the H-inf norm from the normalized fault ``omega_a`` to the output
    error e (m per unit fault) for every lam in ``lambda_interval``. On failure K, Y, W, Y_o are NaN.
    """

    K: np.ndarray
    gamma: float
    lambda_interval: tuple[float, float]
    status: str
    stats: SolverStats
    gain_bound: GainBound
    Y: np.ndarray
    W: np.ndarray
    Y_o: np.ndarray
    lmi_max_eig: tuple[float, float]
    recheck: tuple[RecheckPoint, ...]
    L: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    margin: float = LMI_MARGIN

    @property
    def ok(self) -> bool:
        """Optimal, both end LMIs below -margin, and every recheck point stable, LMI-negative and
        with sweep H-inf norm <= gamma (1 + HINF_RTOL)."""
        if self.status != "optimal" or not self.recheck:
            return False
        if not all(e < -self.margin for e in self.lmi_max_eig):
            return False
        return all(
            r.lmi_max_eig < 0.0 and r.max_real_pole < 0.0 and r.hinf_norm <= self.gamma * (1.0 + HINF_RTOL)
            for r in self.recheck
        )

    def covers(self, eigs: Sequence[float] | np.ndarray, tol: float = 1e-9) -> bool:
        """True when every eigenvalue of H lies in the certified interval (``tol`` absolute)."""
        lo, hi = self.lambda_interval
        ev = np.asarray(eigs, dtype=float).ravel()
        return bool(np.all((ev >= lo - tol) & (ev <= hi + tol)))

    def to_json(self) -> dict[str, Any]:
        """JSON-able dict; non-finite numbers become None."""
        return {
            "K": _matrix_json(self.K),
            "gamma": _finite_or_none(self.gamma),
            "lambda_interval": [self.lambda_interval[0], self.lambda_interval[1]],
            "status": self.status,
            "ok": self.ok,
            "solve_time_s": self.stats.solve_time_s,
            "stats": self.stats.to_json(),
            "gain_bound": self.gain_bound.to_json(),
            "lmi_max_eig": [_finite_or_none(e) for e in self.lmi_max_eig],
            "margin": self.margin,
            "L": _matrix_json(self.L),
            "recheck": [r.to_json() for r in self.recheck],
        }


@dataclass(frozen=True)
class PaperLmiDiagnosis:
    """Outcome of Theorem 2's LMI (25) as printed."""

    status: str
    feasible: bool
    reason: str
    xi2_eigs: tuple[float, ...]
    vpsi_block: list[list[float]]


@dataclass(frozen=True, eq=False)
class FlqrDesign:
    """FLQR baseline: ``K = -B^T Q`` with ``A^T Q + Q A - 2 eps Q B B^T Q + eps I < 0``."""

    K: np.ndarray
    Q: np.ndarray
    eps_min: float
    residual_max_eig: float
    status: str


@dataclass(frozen=True, eq=False)
class ObserverDesign:
    """Luenberger gain of (13)-(14): eig(A - L C) = poles (1/s)."""

    L: np.ndarray
    poles: tuple[complex, ...]
    method: str


@dataclass(frozen=True, eq=False)
class RegulatorSolution:
    """Solution of ``X A1 = A X + B U + E``, ``0 = C X + D U + F``; residual: max abs entry."""

    X: np.ndarray
    U: np.ndarray
    residual: float


# --- helpers ---------------------------------------------------------------------------------------
def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _matrix_json(M: np.ndarray) -> list[list[float | None]]:
    return [[_finite_or_none(float(v)) for v in row] for row in np.atleast_2d(M)]


def _check_plant(plant: Any) -> Plant:
    if not isinstance(plant, Plant):
        raise TypeError(f"plant: expected a gcs.control.model.Plant, got {type(plant).__name__}")
    return plant


def _check_interval(lambda_interval: Any) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in lambda_interval)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"lambda_interval: expected (lo, hi), got {lambda_interval!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"lambda_interval: ends must be finite, got ({lo}, {hi})")
    if lo <= 0.0:
        raise ValueError(f"lambda_interval: lo must be > 0 (eigenvalues of a valid H are positive), got {lo}")
    if lo > hi:
        raise ValueError(f"lambda_interval: lo ({lo}) must not exceed hi ({hi})")
    return lo, hi


def input_matrix_fault(plant: Plant) -> np.ndarray:
    """``B_a = B D_a`` with ``D_a = diag(INPUT_BOUNDS)`` (the fault enters scaled by the input bounds)."""
    if plant.m != INPUT_BOUNDS.shape[0]:
        raise DimensionError(
            f"plant: INPUT_BOUNDS has {INPUT_BOUNDS.shape[0]} entries but the plant has m = {plant.m} inputs"
        )
    return plant.B @ np.diag(INPUT_BOUNDS)


def frftc_lmi_matrix(
    plant: Plant,
    L: np.ndarray,
    Y: np.ndarray,
    W: np.ndarray,
    Y_o: np.ndarray,
    gamma: float,
    lam: float,
    B_a: np.ndarray | None = None,
) -> np.ndarray:
    """The repaired LMI matrix (numpy, symmetric) at ``lam``; negative definite iff certified."""
    A, B, C = plant.A, plant.B, plant.C
    n, p = plant.n, plant.p
    Ba = input_matrix_fault(plant) if B_a is None else B_a
    mw = Ba.shape[1]
    LC = L @ C
    ALC = A - LC
    X11 = A @ Y + Y @ A.T + lam * (B @ W + W.T @ B.T)
    M = np.block(
        [
            [X11, -LC @ Y_o, Ba, (C @ Y).T],
            [(-LC @ Y_o).T, ALC @ Y_o + Y_o @ ALC.T, np.zeros((n, mw)), np.zeros((n, p))],
            [Ba.T, np.zeros((mw, n)), -np.eye(mw), np.zeros((mw, p))],
            [C @ Y, np.zeros((p, n)), np.zeros((p, mw)), -(gamma**2) * np.eye(p)],
        ]
    )
    return 0.5 * (M + M.T)


# --- H-infinity norm -------------------------------------------------------------------------------
def _sigma_max(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Largest singular value of ``C (jw I - A)^-1 B + D`` for each w (batched)."""
    n = A.shape[0]
    M = 1j * w[:, None, None] * np.eye(n)[None] - A[None]
    G = C[None] @ np.linalg.solve(M, np.broadcast_to(B, (w.size, *B.shape))) + D[None]
    return np.linalg.svd(G, compute_uv=False)[:, 0]


def hinf_norm(A: Any, B: Any, C: Any, D: Any = None, n_freq: int = 400) -> float:
    """H-inf norm of ``C (sI - A)^-1 B + D`` by a log frequency sweep plus local refinement.

    The sweep spans two decades beyond the poles' magnitudes, includes w = 0 and the poles' imaginary
    parts (resonances), then refines the best grid point with a bounded scalar search. Returns inf
    when A is not Hurwitz (max Re eig >= -1e-12).
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    A = check_matrix("A", A, (n, n))
    B = np.asarray(B, dtype=float)
    B = check_matrix("B", B, (n, B.shape[1] if B.ndim == 2 else -1))
    C = np.asarray(C, dtype=float)
    C = check_matrix("C", C, (C.shape[0] if C.ndim == 2 else -1, n))
    p, m = C.shape[0], B.shape[1]
    D = np.zeros((p, m)) if D is None else check_matrix("D", D, (p, m))
    if n_freq < 10:
        raise ValueError(f"n_freq must be >= 10, got {n_freq}")
    if n == 0:
        return float(np.linalg.svd(D, compute_uv=False)[0]) if D.size else 0.0
    poles = np.linalg.eigvals(A)
    if np.max(poles.real) >= -1e-12:
        return math.inf
    mags = np.abs(poles)
    w_lo = max(float(mags.min()), 1e-6) / 100.0
    w_hi = max(float(mags.max()), 1e-6) * 100.0
    w = np.unique(
        np.concatenate([[0.0], np.logspace(np.log10(w_lo), np.log10(w_hi), n_freq), np.abs(poles.imag)])
    )
    s = _sigma_max(A, B, C, D, w)
    k = int(np.argmax(s))
    best = float(s[k])
    if 0 < k < w.size - 1:
        a, b = w[k - 1], w[k + 1]
        res = minimize_scalar(
            lambda x: -float(_sigma_max(A, B, C, D, np.array([x]))[0]),
            bounds=(a, b),
            method="bounded",
            options={"xatol": 1e-10 * max(1.0, b)},
        )
        best = max(best, -float(res.fun))
    elif k == w.size - 1:
        # Peak at the top of the sweep: only a feedthrough limit can exceed it.
        best = max(best, float(np.linalg.svd(D, compute_uv=False)[0]))
    return best


# --- repaired FRFTC LMI ----------------------------------------------------------------------------
@dataclass
class _FrftcProblem:
    """A cvxpy Problem built once per (n, m, mw, p, bound kind); data enter as Parameters (DPP)."""

    problem: cp.Problem
    params: dict[str, cp.Parameter]
    Y: cp.Variable
    W: cp.Variable
    Y_o: cp.Variable
    g2: cp.Variable
    lock: threading.Lock


_CACHE: dict[tuple[int, int, int, int, str], _FrftcProblem] = {}
_CACHE_LOCK = threading.Lock()


def _build_frftc_problem(n: int, m: int, mw: int, p: int, kind: str) -> _FrftcProblem:
    par = {
        "A": cp.Parameter((n, n), name="A"),
        "B_lo": cp.Parameter((n, m), name="B_lo"),  # lam_lo * B (a product of parameters is not DPP)
        "B_hi": cp.Parameter((n, m), name="B_hi"),
        "B_a": cp.Parameter((n, mw), name="B_a"),
        "C": cp.Parameter((p, n), name="C"),
        "LC": cp.Parameter((n, n), name="LC"),
        "ALC": cp.Parameter((n, n), name="ALC"),
        "eps_yo": cp.Parameter(nonneg=True, name="eps_yo"),
    }
    if kind == "disk":
        par["center"] = cp.Parameter(nonneg=True, name="center")
        par["radius"] = cp.Parameter(nonneg=True, name="radius")
    else:
        par["norm_max"] = cp.Parameter(nonneg=True, name="norm_max")
    Y = cp.Variable((n, n), symmetric=True, name="Y")
    W = cp.Variable((m, n), name="W")
    Y_o = cp.Variable((n, n), symmetric=True, name="Y_o")
    g2 = cp.Variable(nonneg=True, name="gamma2")
    two_margin = 2.0 * LMI_MARGIN
    A, C, LC, ALC, Ba = par["A"], par["C"], par["LC"], par["ALC"], par["B_a"]
    cons: list[cp.Constraint] = [Y_o >> par["eps_yo"] * np.eye(n)]
    z = np.zeros
    N = 2 * n + mw + p
    obs = ALC @ Y_o + Y_o @ ALC.T
    cross = -LC @ Y_o
    CY = C @ Y
    for Bl in (par["B_lo"], par["B_hi"]):
        AYl = A @ Y + Bl @ W
        M = cp.bmat(
            [
                [AYl + AYl.T, cross, Ba, CY.T],
                [cross.T, obs, z((n, mw)), z((n, p))],
                [Ba.T, z((mw, n)), -np.eye(mw), z((mw, p))],
                [CY, z((p, n)), z((p, mw)), -g2 * np.eye(p)],
            ]
        )
        cons.append(M << -two_margin * np.eye(N))
        if kind == "disk":
            c, r = par["center"], par["radius"]
            off = c * Y + AYl
            Dk = cp.bmat([[-r * Y, off], [off.T, -r * Y]])
            cons.append(Dk << -two_margin * np.eye(2 * n))
    if kind == "norm":
        nm = par["norm_max"]
        cons.append(cp.bmat([[nm * np.eye(m), W], [W.T, nm * np.eye(n)]]) >> 0)
        cons.append(Y >> np.eye(n))
    prob = cp.Problem(cp.Minimize(g2), cons)
    assert prob.is_dpp()
    return _FrftcProblem(prob, par, Y, W, Y_o, g2, threading.Lock())


def _get_problem(n: int, m: int, mw: int, p: int, kind: str) -> _FrftcProblem:
    key = (n, m, mw, p, kind)
    with _CACHE_LOCK:
        prob = _CACHE.get(key)
        if prob is None:
            prob = _build_frftc_problem(n, m, mw, p, kind)
            _CACHE[key] = prob
        return prob


def synthesize_frftc(
    plant: Plant,
    L: Any,
    lambda_interval: tuple[float, float] = (0.1, 5.5),
    *,
    bound: GainBound | None = None,
    eps_yo: float = 1e-3,
    grid: int = 21,
) -> FrftcDesign:
    """Solve the repaired LMI at both ends of ``lambda_interval`` minimizing gamma^2 (CLARABEL).

    ``L`` (n, p) is the Luenberger gain; ``bound`` defaults to :data:`DEFAULT_GAIN_BOUND`;
    ``Y_o >= eps_yo I`` fixes the observer block's scale. The result is re-checked on ``grid``
    points of the interval (LMI eigenvalues in numpy, closed-loop poles, sweep H-inf norm).
    Solver failure never raises: the status is returned with NaN matrices. Bad arguments raise
    ValueError / DimensionError.
    """
    plant = _check_plant(plant)
    n, m, p = plant.n, plant.m, plant.p
    Lm = check_matrix("L", L, (n, p))
    lo, hi = _check_interval(lambda_interval)
    bound = DEFAULT_GAIN_BOUND if bound is None else bound
    if not isinstance(bound, GainBound):
        raise TypeError(f"bound: expected a GainBound, got {type(bound).__name__}")
    if not (math.isfinite(eps_yo) and eps_yo > 0.0):
        raise ValueError(f"eps_yo must be positive and finite, got {eps_yo}")
    if isinstance(grid, bool) or not isinstance(grid, int) or grid < 2:
        raise ValueError(f"grid must be an integer >= 2 (it includes both ends), got {grid!r}")
    Ba = input_matrix_fault(plant)
    mw = Ba.shape[1]
    A, B, C = plant.A, plant.B, plant.C
    LC = Lm @ C

    fp = _get_problem(n, m, mw, p, bound.kind)
    with fp.lock:
        P = fp.params
        P["A"].value = A
        P["B_lo"].value = lo * B
        P["B_hi"].value = hi * B
        P["B_a"].value = Ba
        P["C"].value = C
        P["LC"].value = LC
        P["ALC"].value = A - LC
        P["eps_yo"].value = eps_yo
        if bound.kind == "disk":
            P["center"].value = bound.center
            P["radius"].value = bound.radius
        else:
            P["norm_max"].value = bound.norm_max
        t0 = time.perf_counter()
        try:
            fp.problem.solve(solver=SOLVER, **_SOLVER_OPTS)
            status = str(fp.problem.status)
        except cp.error.SolverError:
            status = "solver_error"
        wall = time.perf_counter() - t0
        st = fp.problem.solver_stats
        solve_t = float(st.solve_time) if st is not None and st.solve_time is not None else wall
        iters = int(st.num_iters) if st is not None and st.num_iters is not None else None
        stats = SolverStats(SOLVER, status, solve_t, max(wall - solve_t, 0.0), iters)
        if status == "optimal":
            Y = np.array(fp.Y.value, dtype=float)
            W = np.array(fp.W.value, dtype=float)
            Y_o = np.array(fp.Y_o.value, dtype=float)
            g2 = float(np.asarray(fp.g2.value, dtype=float))
        else:
            Y = np.full((n, n), np.nan)
            W = np.full((m, n), np.nan)
            Y_o = np.full((n, n), np.nan)
            g2 = math.nan

    if status != "optimal":
        return FrftcDesign(
            K=np.full((m, n), np.nan),
            gamma=math.nan,
            lambda_interval=(lo, hi),
            status=status,
            stats=stats,
            gain_bound=bound,
            Y=Y,
            W=W,
            Y_o=Y_o,
            lmi_max_eig=(math.nan, math.nan),
            recheck=(),
            L=Lm,
        )
    Y = 0.5 * (Y + Y.T)
    Y_o = 0.5 * (Y_o + Y_o.T)
    K = np.linalg.solve(Y.T, W.T).T  # K = W Y^-1
    gamma = math.sqrt(max(g2, 0.0))

    def lmi_eig(lam: float) -> float:
        return float(np.linalg.eigvalsh(frftc_lmi_matrix(plant, Lm, Y, W, Y_o, gamma, lam, Ba))[-1])

    recheck = []
    for lam in np.linspace(lo, hi, grid):
        Acl = A + lam * B @ K
        recheck.append(
            RecheckPoint(
                lam=float(lam),
                lmi_max_eig=lmi_eig(float(lam)),
                max_real_pole=float(np.max(np.linalg.eigvals(Acl).real)),
                hinf_norm=hinf_norm(Acl, Ba, C),
            )
        )
    return FrftcDesign(
        K=K,
        gamma=gamma,
        lambda_interval=(lo, hi),
        status=status,
        stats=stats,
        gain_bound=bound,
        Y=Y,
        W=W,
        Y_o=Y_o,
        lmi_max_eig=(lmi_eig(lo), lmi_eig(hi)),
        recheck=tuple(recheck),
        L=Lm,
    )


# --- Theorem 2 as printed --------------------------------------------------------------------------
def _state_names(n: int) -> tuple[str, ...]:
    return _STATE_NAMES_38 if n == 4 else tuple(f"x{i + 1}" for i in range(n))


def diagnose_paper_lmi(plant: Plant, L: Any, lambdas: Sequence[float] | np.ndarray) -> PaperLmiDiagnosis:
    """Solve Theorem 2's LMI (25) exactly as printed (common Y, W, gamma^2 for every lam in
    ``lambdas``; ``Xi2 = (A - LC) + (A - LC)^T``, i.e. the identity as Lyapunov matrix on the
    observer part) with CLARABEL and explain the outcome.

    For (38) it is infeasible: C measures only x and z, so the columns of LC on v and psi_V vanish and
    the (v, psi_V) block of A - LC is A's own ``[[0, 0], [0.0101, 0]]`` whatever L is; its symmetric
    part has zero diagonal, so Xi2 (a principal block of (25)) cannot be negative definite.
    """
    plant = _check_plant(plant)
    n, m, p = plant.n, plant.m, plant.p
    Lm = check_matrix("L", L, (n, p))
    lams = [float(v) for v in np.asarray(lambdas, dtype=float).ravel()]
    if not lams or not all(math.isfinite(v) for v in lams):
        raise ValueError(f"lambdas: expected a non-empty sequence of finite eigenvalues, got {lambdas!r}")
    A, B, C = plant.A, plant.B, plant.C
    Ba = input_matrix_fault(plant)
    mw = Ba.shape[1]
    ALC = A - Lm @ C
    Xi2 = ALC + ALC.T
    xi2_eigs = tuple(float(v) for v in np.linalg.eigvalsh(Xi2))

    Y = cp.Variable((n, n), symmetric=True)
    W = cp.Variable((m, n))
    g2 = cp.Variable(nonneg=True)
    N = 2 * n + mw + p
    cons = []
    for lam in lams:
        X1 = A @ Y + lam * (B @ W)
        M = cp.bmat(
            [
                [X1 + X1.T, -Lm @ C, Ba, (C @ Y).T],
                [(-Lm @ C).T, Xi2, np.zeros((n, mw)), np.zeros((n, p))],
                [Ba.T, np.zeros((mw, n)), -np.eye(mw), np.zeros((mw, p))],
                [C @ Y, np.zeros((p, n)), np.zeros((p, mw)), -g2 * np.eye(p)],
            ]
        )
        cons.append(M << -LMI_MARGIN * np.eye(N))
    prob = cp.Problem(cp.Minimize(g2), cons)
    try:
        prob.solve(solver=SOLVER, **_SOLVER_OPTS)
        status = str(prob.status)
    except cp.error.SolverError:
        status = "solver_error"
    feasible = status == "optimal"

    # States C does not see: the matching columns of LC are zero, so A - LC keeps A's columns there.
    unmeasured = [j for j in range(n) if np.allclose(C[:, j], 0.0)]
    names = _state_names(n)
    block = ALC[np.ix_(unmeasured, unmeasured)] if unmeasured else np.zeros((0, 0))
    vpsi = [[float(v) for v in row] for row in block]
    xi2_max = xi2_eigs[-1] if xi2_eigs else math.nan
    if feasible:
        reason = f"LMI (25) is feasible at lambdas {lams}; max eig(Xi2) = {xi2_max:.4g}"
    elif xi2_max >= -LMI_MARGIN:
        measured = [names[j] for j in range(n) if j not in unmeasured]
        if unmeasured:
            un = ", ".join(names[j] for j in unmeasured)
            sym = block + block.T
            diag_note = (
                "its symmetric part has zero diagonal"
                if np.allclose(np.diag(sym), 0.0)
                else f"its symmetric part has eigenvalues {np.round(np.linalg.eigvalsh(sym), 6).tolist()}"
            )
            reason = (
                f"Theorem 2's LMI (25) is infeasible ({status}): C measures only {', '.join(measured)}, "
                f"so the ({un}) block of A - LC equals A's own {np.round(block, 6).tolist()} whatever L is; "
                f"{diag_note}, so Xi2 = (A-LC)+(A-LC)^T, a principal block of (25), cannot be negative "
                f"definite (max eig(Xi2) = {xi2_max:.4g} >= 0). Use the repaired LMI with a free "
                "Lyapunov block P_o on the observer error."
            )
        else:
            reason = (
                f"Theorem 2's LMI (25) is infeasible ({status}): Xi2 = (A-LC)+(A-LC)^T, a principal "
                f"block of (25), is not negative definite for this L (max eig(Xi2) = {xi2_max:.4g})."
            )
    else:
        reason = (
            f"solver status {status}; Xi2 is negative definite (max eig {xi2_max:.4g}), so the obstruction "
            "is in the controller block (e.g. the gamma / gain trade-off)"
        )
    return PaperLmiDiagnosis(
        status=status, feasible=feasible, reason=reason, xi2_eigs=xi2_eigs, vpsi_block=vpsi
    )


# --- FLQR baseline ---------------------------------------------------------------------------------
def synthesize_flqr(plant: Plant, eps_min: float, margin: float = 1e-6) -> FlqrDesign:
    """FLQR of the paper's comparison: ``K = -B^T Q`` with
    ``A^T Q + Q A - 2 eps Q B B^T Q + eps I < 0`` (the paper prints ``K = B^T Q``; with its law
    ``u = (H (x) K) Phi`` the minus sign is what stabilizes).

    The strict inequality is obtained from the Riccati equation with ``(eps + margin) I``:
    ``solve_continuous_are(A, B, (eps + margin) I, I / (2 eps))``, whose residual in the inequality is
    ``-margin I``. Then ``A + lam B K`` is Hurwitz for every ``lam >= eps`` (V = x'Qx decreases since
    ``-2 lam Q B B' Q <= -2 eps Q B B' Q``).
    """
    plant = _check_plant(plant)
    eps = float(eps_min)
    if not (math.isfinite(eps) and eps > 0.0):
        raise ValueError(f"eps_min must be positive and finite (min eigenvalue of H), got {eps_min}")
    if not (math.isfinite(margin) and margin > 0.0):
        raise ValueError(f"margin must be positive and finite, got {margin}")
    A, B = plant.A, plant.B
    n, m = plant.n, plant.m
    try:
        Q = sla.solve_continuous_are(A, B, (eps + margin) * np.eye(n), np.eye(m) / (2.0 * eps))
    except (np.linalg.LinAlgError, ValueError) as exc:
        nan = np.full((n, n), np.nan)
        return FlqrDesign(np.full((m, n), np.nan), nan, eps, math.nan, f"riccati_failed: {exc}")
    Q = 0.5 * (Q + Q.T)
    R = A.T @ Q + Q @ A - 2.0 * eps * Q @ B @ B.T @ Q + eps * np.eye(n)
    res = float(np.linalg.eigvalsh(0.5 * (R + R.T))[-1])
    q_min = float(np.linalg.eigvalsh(Q)[0])
    status = "optimal" if res < 0.0 and q_min > 0.0 else "inaccurate"
    return FlqrDesign(K=-B.T @ Q, Q=Q, eps_min=eps, residual_max_eig=res, status=status)


# --- observer --------------------------------------------------------------------------------------
def observer_gain(plant: Plant, poles: Sequence[complex] | None = None) -> ObserverDesign:
    """Luenberger gain L of (13)-(14): eig(A - L C) = ``poles`` by pole placement on (A^T, C^T).

    Default :data:`DEFAULT_OBSERVER_POLES` (-3, -3.5, -4, -4.5) 1/s for (38); for another n, a
    linear spread over [-3, -4.5]. Raises AssumptionError when (A, C) is not detectable.
    """
    plant = _check_plant(plant)
    n = plant.n
    bad = undetectable_modes(plant.A, plant.C)
    if bad:
        raise AssumptionError(
            "(A,C) not detectable: no observer gain exists (unobservable modes with Re >= 0: "
            + ", ".join(f"{s.real:.4g}{s.imag:+.4g}j" for s in bad)
            + ")"
        )
    if poles is None:
        pl = np.array(DEFAULT_OBSERVER_POLES if n == 4 else np.linspace(-3.0, -4.5, n), dtype=complex)
    else:
        pl = np.asarray(poles, dtype=complex).ravel()
    if pl.size != n:
        raise DimensionError(f"poles: expected {n} poles, got {pl.size}")
    if np.any(pl.real >= 0.0):
        raise ValueError(f"poles: observer poles must have negative real parts, got {pl.tolist()}")
    if np.all(pl.imag == 0):
        pl_arg: np.ndarray = pl.real
    else:
        pl_arg = pl
    try:
        res = place_poles(plant.A.T, plant.C.T, pl_arg)
    except ValueError as exc:
        raise ValueError(f"poles: cannot place {pl.tolist()}: {exc}") from exc
    Lg = np.asarray(res.gain_matrix, dtype=float).T
    return ObserverDesign(
        L=Lg, poles=tuple(complex(v) for v in pl), method=f"place_poles({res.computed_poles.size})"
    )


# --- regulator equations ---------------------------------------------------------------------------
_REG_TOL = 1e-8


def regulator_equations(plant: Plant, A1: Any, E: Any, F: Any) -> RegulatorSolution:
    """Solve (10): ``X A1 = A X + B U + E``, ``0 = C X + D U + F`` for X (n, q), U (m, q).

    One linear system in (vec X, vec U) via Kronecker products (column-major vec):
    ``(A1^T (x) I - I (x) A) vec X - (I (x) B) vec U = vec E`` and
    ``(I (x) C) vec X + (I (x) D) vec U = -vec F``. Least squares, then ValueError if the residual
    exceeds 1e-8 (relative): no solution (e.g. a transmission zero at an eigenvalue of A1).
    """
    plant = _check_plant(plant)
    n, m, p = plant.n, plant.m, plant.p
    A1a = np.asarray(A1, dtype=float)
    q = A1a.shape[0] if A1a.ndim == 2 else -1
    A1a = check_matrix("A1", A1a, (q, q))
    Ea = check_matrix("E", E, (n, q))
    Fa = check_matrix("F", F, (p, q))
    Iq = np.eye(q)
    M = np.block(
        [
            [np.kron(A1a.T, np.eye(n)) - np.kron(Iq, plant.A), -np.kron(Iq, plant.B)],
            [np.kron(Iq, plant.C), np.kron(Iq, plant.D)],
        ]
    )
    rhs = np.concatenate([Ea.ravel(order="F"), -Fa.ravel(order="F")])
    sol, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    X = sol[: n * q].reshape((n, q), order="F")
    U = sol[n * q :].reshape((m, q), order="F")
    r1 = X @ A1a - plant.A @ X - plant.B @ U - Ea
    r2 = plant.C @ X + plant.D @ U + Fa
    residual = float(max(np.max(np.abs(r1), initial=0.0), np.max(np.abs(r2), initial=0.0)))
    scale = max(1.0, float(np.max(np.abs(rhs), initial=0.0)))
    if residual > _REG_TOL * scale:
        raise ValueError(
            f"regulator equations (10) have no solution: residual {residual:.3g} > {_REG_TOL * scale:.3g} "
            "(an eigenvalue of A1 is a transmission zero of (A, B, C, D), or the output is not reachable)"
        )
    return RegulatorSolution(X=X, U=U, residual=residual)


def regulator_for_eigenvalue(plant: Plant, A1: Any, E: Any, lam: float, F: Any = None) -> RegulatorSolution:
    """(27): ``X A1 = A X + lam B U + E``, ``0 = C X (+ D U + F)``; F defaults to 0 as printed."""
    plant = _check_plant(plant)
    lam = float(lam)
    if not (math.isfinite(lam) and lam != 0.0):
        raise ValueError(f"lam must be a finite nonzero eigenvalue of H, got {lam}")
    A1a = np.asarray(A1, dtype=float)
    q = A1a.shape[0] if A1a.ndim == 2 else 0
    Fa = np.zeros((plant.p, q)) if F is None else F
    scaled = Plant(plant.A, lam * plant.B, plant.C, lam * plant.D)
    return regulator_equations(scaled, A1a, E, Fa)


def leader_reference(plant: Plant, omega_rad_s: float) -> RegulatorSolution:
    """Leader on the circle: exosystem ``v = [r_x, r_z]``, ``v' = A1 v`` (A1 = exosystem(w)), E = 0,
    F = -I (so e = C x - r). Then ``x_ref = X v`` and ``u_ref = U v``; for (38) ``X[0:2] = I``."""
    plant = _check_plant(plant)
    if plant.p != 2:
        raise DimensionError(f"plant: the circle reference needs p = 2 outputs (x, z), got p = {plant.p}")
    A1 = exosystem(omega_rad_s)
    return regulator_equations(plant, A1, np.zeros((plant.n, 2)), -np.eye(2))


# --- defaults --------------------------------------------------------------------------------------
_DEFAULT_CACHE: dict[tuple[bytes, tuple[float, float], GainBound], tuple[FrftcDesign, ObserverDesign]] = {}


def default_design(
    plant: Plant | None = None,
    lambda_interval: tuple[float, float] = (0.1, 5.5),
    bound: GainBound | None = None,
) -> tuple[FrftcDesign, ObserverDesign]:
    """Default observer (:data:`DEFAULT_OBSERVER_POLES`) and FRFTC gain (``bound``, default
    :data:`DEFAULT_GAIN_BOUND`) for ``plant`` (default (38)) on ``lambda_interval``; memoized per
    plant, interval and bound."""
    plant = paper_plant() if plant is None else _check_plant(plant)
    lo, hi = _check_interval(lambda_interval)
    bound = DEFAULT_GAIN_BOUND if bound is None else bound
    key = (
        b"".join(
            np.ascontiguousarray(M).tobytes() + str(M.shape).encode()
            for M in (plant.A, plant.B, plant.C, plant.D)
        ),
        (lo, hi),
        bound,
    )
    hit = _DEFAULT_CACHE.get(key)
    if hit is not None:
        return hit
    check_assumption1(plant)
    obs = observer_gain(plant)
    design = synthesize_frftc(plant, obs.L, (lo, hi), bound=bound)
    _DEFAULT_CACHE[key] = (design, obs)
    return design, obs
