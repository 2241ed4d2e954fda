"""The repaired FRFTC LMI (Theorem 2 with a free observer Lyapunov block) and its synthesis.

Sign convention (the paper's): the consensus law is ``u = (H (x) K) Phi``, so each modal subsystem is
``A + lam B K`` with ``lam`` an eigenvalue of H; a stabilizing K is "negative" (e.g. FLQR's
``K = -B^T Q``).

The repaired LMI (README, "The math, in this project's words", "The repaired LMI"). With the
Lyapunov matrix ``diag(P, P_o)`` on the composite state ``(eta, delta)`` of (29) and the congruence
``diag(Y, Y_o) = diag(P, P_o)^-1``::

    [[AY + YA' + lam(BW + W'B'),  -LC Y_o,                   B_a,  (CY)'    ],
     [*,                           (A-LC)Y_o + Y_o(A-LC)',    0,    0        ],
     [*,                           *,                         -I,   0        ],
     [*,                           *,                         *,    -g^2 I   ]]  <  0

which is linear in (Y, W, Y_o, g^2) and affine in lam: it holds on all of [lam_lo, lam_hi] once it
holds at both ends (convex combination of the two matrices). ``K = W Y^-1``; the bounded real lemma
then gives ``||C (sI - A - lam B K)^-1 B_a||_inf < g`` for every such lam (the observer error is not
driven by the fault, so the composite system has the same norm). Theorem 2 as printed is the same
matrix with ``Y_o = I`` (``gcs.control.design.paper_lmi``).

:func:`frftc_lmi` is the one definition of that matrix: the solver's constraint (cvxpy), the
numpy re-check of a certificate and the printed Theorem 2 are all built by it.

Thread safety: the cvxpy problem (built once per shape, data entered as DPP parameters) is mutable
while it is solved, so each thread gets its own (``threading.local``): :func:`synthesize_frftc`
may run in a worker thread while other threads synthesize or use finished designs.

Pure: numpy, cvxpy (and the standard library).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from gcs.control import paper
from gcs.control.checks import check_lambda_interval, check_matrix
from gcs.control.design.designs import FrftcDesign, RecheckPoint
from gcs.control.design.gain_bound import DEFAULT_GAIN_BOUND, GainBound
from gcs.control.design.hinf import hinf_norm
from gcs.control.design.solver import LMI_MARGIN, solve
from gcs.control.model import Plant, check_plant, fault_input_matrix

__all__ = ["frftc_lmi", "frftc_lmi_matrix", "synthesize_frftc"]


def frftc_lmi(
    A: Any,
    B: Any,
    lam: float,
    C: Any,
    LC: Any,
    ALC: Any,
    B_a: Any,
    Y: Any,
    W: Any,
    Y_o: Any,
    gamma2: Any,
    bmat: Callable[[list[list[Any]]], Any],
) -> Any:
    """The repaired LMI matrix at ``lam``, from numpy arrays (``bmat=np.block``) or cvxpy
    expressions (``bmat=cp.bmat``). ``LC = L C`` and ``ALC = A - L C`` come precomputed (as cvxpy
    parameters they cannot be formed inside a DPP problem); ``gamma2`` is gamma^2."""
    n, mw = B_a.shape
    p = C.shape[0]
    z = np.zeros
    x12 = -LC @ Y_o
    return bmat(
        [
            [A @ Y + Y @ A.T + lam * (B @ W + W.T @ B.T), x12, B_a, (C @ Y).T],
            [x12.T, ALC @ Y_o + Y_o @ ALC.T, z((n, mw)), z((n, p))],
            [B_a.T, z((mw, n)), -np.eye(mw), z((mw, p))],
            [C @ Y, z((p, n)), z((p, mw)), -gamma2 * np.eye(p)],
        ]
    )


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
    Ba = fault_input_matrix(plant) if B_a is None else B_a
    LC = L @ C
    M = frftc_lmi(A, B, lam, C, LC, A - LC, Ba, Y, W, Y_o, gamma**2, np.block)
    return np.asarray(0.5 * (M + M.T))


# --- the cvxpy problem, one per thread and shape ---------------------------------------------------
@dataclass
class _FrftcProblem:
    """A cvxpy Problem built once per (n, m, mw, p, bound kind); data enter as Parameters (DPP)."""

    problem: cp.Problem
    params: dict[str, cp.Parameter]
    Y: cp.Variable
    W: cp.Variable
    Y_o: cp.Variable
    g2: cp.Variable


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
    A = par["A"]
    cons: list[cp.Constraint] = [Y_o >> par["eps_yo"] * np.eye(n)]
    N = 2 * n + mw + p
    for Bl in (par["B_lo"], par["B_hi"]):
        # lam is folded into the parameter Bl = lam B, hence lam = 1 here.
        M = frftc_lmi(A, Bl, 1.0, par["C"], par["LC"], par["ALC"], par["B_a"], Y, W, Y_o, g2, cp.bmat)
        cons.append(M << -two_margin * np.eye(N))
        if kind == "disk":
            c, r = par["center"], par["radius"]
            off = c * Y + A @ Y + Bl @ W
            cons.append(cp.bmat([[-r * Y, off], [off.T, -r * Y]]) << -two_margin * np.eye(2 * n))
    if kind == "norm":
        nm = par["norm_max"]
        cons.append(cp.bmat([[nm * np.eye(m), W], [W.T, nm * np.eye(n)]]) >> 0)
        cons.append(Y >> np.eye(n))
    prob = cp.Problem(cp.Minimize(g2), cons)
    if not prob.is_dpp():  # a plain assert would vanish under python -O
        raise RuntimeError("FRFTC LMI problem is not DPP: its parameters would be re-canonicalized per solve")
    return _FrftcProblem(prob, par, Y, W, Y_o, g2)


_THREAD = threading.local()


def _problem_for_thread(n: int, m: int, mw: int, p: int, kind: str) -> _FrftcProblem:
    """This thread's problem for the shape (built on first use: ~0.1 s with its first solve)."""
    problems: dict[tuple[int, int, int, int, str], _FrftcProblem] | None = getattr(_THREAD, "problems", None)
    if problems is None:
        problems = _THREAD.problems = {}
    key = (n, m, mw, p, kind)
    fp = problems.get(key)
    if fp is None:
        fp = problems[key] = _build_frftc_problem(n, m, mw, p, kind)
    return fp


# --- synthesis -------------------------------------------------------------------------------------
def synthesize_frftc(
    plant: Plant,
    L: Any,
    lambda_interval: tuple[float, float] = paper.LAMBDA_INTERVAL,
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
    ValueError / DimensionError / TypeError. Safe to call from any thread (see the module doc).
    """
    plant = check_plant(plant)
    n, m, p = plant.n, plant.m, plant.p
    Lm = check_matrix("L", L, (n, p))
    lo, hi = check_lambda_interval(lambda_interval)
    bound = DEFAULT_GAIN_BOUND if bound is None else bound
    if not isinstance(bound, GainBound):
        raise TypeError(f"bound: expected a GainBound, got {type(bound).__name__}")
    if not (math.isfinite(eps_yo) and eps_yo > 0.0):
        raise ValueError(f"eps_yo must be positive and finite, got {eps_yo}")
    if isinstance(grid, bool) or not isinstance(grid, int) or grid < 2:
        raise ValueError(f"grid must be an integer >= 2 (it includes both ends), got {grid!r}")
    Ba = fault_input_matrix(plant)
    mw = Ba.shape[1]
    A, B, C = plant.A, plant.B, plant.C
    LC = Lm @ C

    fp = _problem_for_thread(n, m, mw, p, bound.kind)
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
    stats = solve(fp.problem)
    if stats.status == "optimal":
        Y = np.array(fp.Y.value, dtype=float)
        W = np.array(fp.W.value, dtype=float)
        Y_o = np.array(fp.Y_o.value, dtype=float)
        Y = 0.5 * (Y + Y.T)
        Y_o = 0.5 * (Y_o + Y_o.T)
        K = np.linalg.solve(Y.T, W.T).T  # K = W Y^-1
        gamma = math.sqrt(max(float(np.asarray(fp.g2.value, dtype=float)), 0.0))
        lmi_ends, recheck = _recheck(plant, Lm, Ba, K, Y, W, Y_o, gamma, np.linspace(lo, hi, grid))
    else:
        Y = Y_o = np.full((n, n), np.nan)
        W = K = np.full((m, n), np.nan)
        gamma = math.nan
        lmi_ends, recheck = (math.nan, math.nan), ()
    return FrftcDesign(
        K=K,
        gamma=gamma,
        lambda_interval=(lo, hi),
        status=stats.status,
        stats=stats,
        gain_bound=bound,
        Y=Y,
        W=W,
        Y_o=Y_o,
        lmi_max_eig=lmi_ends,
        recheck=recheck,
        L=Lm,
        margin=LMI_MARGIN,
    )


def _recheck(
    plant: Plant,
    L: np.ndarray,
    Ba: np.ndarray,
    K: np.ndarray,
    Y: np.ndarray,
    W: np.ndarray,
    Y_o: np.ndarray,
    gamma: float,
    lams: np.ndarray,
) -> tuple[tuple[float, float], tuple[RecheckPoint, ...]]:
    """The certificate re-checked in numpy: LMI max eigenvalue at both ends, and per grid point the
    LMI, the closed-loop poles and the sweep H-inf norm."""
    A, B, C = plant.A, plant.B, plant.C

    def lmi_eig(lam: float) -> float:
        return float(np.linalg.eigvalsh(frftc_lmi_matrix(plant, L, Y, W, Y_o, gamma, lam, Ba))[-1])

    points = []
    for lam in lams:
        Acl = A + lam * B @ K
        points.append(
            RecheckPoint(
                lam=float(lam),
                lmi_max_eig=lmi_eig(float(lam)),
                max_real_pole=float(np.max(np.linalg.eigvals(Acl).real)),
                hinf_norm=hinf_norm(Acl, Ba, C),
            )
        )
    return (lmi_eig(float(lams[0])), lmi_eig(float(lams[-1]))), tuple(points)
