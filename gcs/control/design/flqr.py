"""The FLQR baseline of the paper's comparison: a Riccati-based consensus gain.

Pure: numpy, scipy (and the standard library).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from gcs.control.design.designs import FlqrDesign
from gcs.control.model import Plant, check_plant

__all__ = ["synthesize_flqr"]


def synthesize_flqr(plant: Plant, eps_min: float, margin: float = 1e-6) -> FlqrDesign:
    """FLQR of the paper's comparison: ``K = -B^T Q`` with
    ``A^T Q + Q A - 2 eps Q B B^T Q + eps I < 0`` (the paper prints ``K = B^T Q``; with its law
    ``u = (H (x) K) Phi`` the minus sign is what stabilizes).

    The strict inequality is obtained from the Riccati equation with ``(eps + margin) I``:
    ``solve_continuous_are(A, B, (eps + margin) I, I / (2 eps))``, whose residual in the inequality is
    ``-margin I``. Then ``A + lam B K`` is Hurwitz for every ``lam >= eps`` (V = x'Qx decreases since
    ``-2 lam Q B B' Q <= -2 eps Q B B' Q``).
    """
    plant = check_plant(plant)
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
