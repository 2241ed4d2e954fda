"""H-infinity norm of a continuous-time LTI system by a frequency sweep with local refinement.

Used to re-check every FRFTC certificate (``||C (sI - A - lam B K)^-1 B_a||_inf <= gamma``) and by the
tests' closed-loop property. Pure numpy/scipy.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from gcs.control.checks import check_state_space

__all__ = ["HINF_RTOL", "hinf_norm"]

# Relative tolerance of "sweep H-inf norm <= gamma" (the sweep is exact to ~1e-6; the LMI bound is
# strict, so any excess is a real failure).
HINF_RTOL = 1e-3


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
    A, B, C, D = check_state_space(A, B, C, D)
    n = A.shape[0]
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
