"""Theorem 2's LMI (25) exactly as printed: solve it and explain why it fails for model (38).

As printed, (25) is the repaired LMI of ``gcs.control.design.frftc_lmi`` with the observer block of the
Lyapunov matrix fixed to the identity (``Y_o = I``), so that its (2,2) block is
``Xi2 = (A - LC) + (A - LC)^T``; it is built by the same :func:`frftc_lmi`.
Pure: numpy, cvxpy (and the standard library).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import cvxpy as cp
import numpy as np

from gcs.control.checks import check_matrix
from gcs.control.design.designs import PaperLmiDiagnosis
from gcs.control.design.frftc_lmi import frftc_lmi
from gcs.control.design.solver import LMI_MARGIN, solve
from gcs.control.model import Plant, check_plant, fault_input_matrix

__all__ = ["diagnose_paper_lmi"]

_STATE_NAMES_38 = ("x", "z", "v", "psi_V")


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
    plant = check_plant(plant)
    n, m, p = plant.n, plant.m, plant.p
    Lm = check_matrix("L", L, (n, p))
    lams = [float(v) for v in np.asarray(lambdas, dtype=float).ravel()]
    if not lams or not all(math.isfinite(v) for v in lams):
        raise ValueError(f"lambdas: expected a non-empty sequence of finite eigenvalues, got {lambdas!r}")
    A, B, C = plant.A, plant.B, plant.C
    Ba = fault_input_matrix(plant)
    LC = Lm @ C
    ALC = A - LC
    xi2_eigs = tuple(float(v) for v in np.linalg.eigvalsh(ALC + ALC.T))

    Y = cp.Variable((n, n), symmetric=True)
    W = cp.Variable((m, n))
    g2 = cp.Variable(nonneg=True)
    N = 2 * n + Ba.shape[1] + p
    identity = np.eye(n)  # the printed proof's Lyapunov matrix on the observer error
    cons = [
        frftc_lmi(A, B, lam, C, LC, ALC, Ba, Y, W, identity, g2, cp.bmat) << -LMI_MARGIN * np.eye(N)
        for lam in lams
    ]
    status = solve(cp.Problem(cp.Minimize(g2), cons)).status
    feasible = status == "optimal"

    # States C does not see: the matching columns of LC are zero, so A - LC keeps A's columns there.
    unmeasured = [j for j in range(n) if np.allclose(C[:, j], 0.0)]
    block = ALC[np.ix_(unmeasured, unmeasured)] if unmeasured else np.zeros((0, 0))
    return PaperLmiDiagnosis(
        status=status,
        feasible=feasible,
        reason=_reason(status, feasible, lams, xi2_eigs, unmeasured, block, n),
        xi2_eigs=xi2_eigs,
        unmeasured_block=tuple(tuple(float(v) for v in row) for row in block),
    )


def _reason(
    status: str,
    feasible: bool,
    lams: list[float],
    xi2_eigs: tuple[float, ...],
    unmeasured: list[int],
    block: np.ndarray,
    n: int,
) -> str:
    names = _state_names(n)
    xi2_max = xi2_eigs[-1] if xi2_eigs else math.nan
    if feasible:
        return f"LMI (25) is feasible at lambdas {lams}; max eig(Xi2) = {xi2_max:.4g}"
    if not xi2_max >= -LMI_MARGIN:
        return (
            f"solver status {status}; Xi2 is negative definite (max eig {xi2_max:.4g}), so the obstruction "
            "is in the controller block (e.g. the gamma / gain trade-off)"
        )
    if not unmeasured:
        return (
            f"Theorem 2's LMI (25) is infeasible ({status}): Xi2 = (A-LC)+(A-LC)^T, a principal "
            f"block of (25), is not negative definite for this L (max eig(Xi2) = {xi2_max:.4g})."
        )
    measured = [names[j] for j in range(n) if j not in unmeasured]
    un = ", ".join(names[j] for j in unmeasured)
    sym = block + block.T
    diag_note = (
        "its symmetric part has zero diagonal"
        if np.allclose(np.diag(sym), 0.0)
        else f"its symmetric part has eigenvalues {np.round(np.linalg.eigvalsh(sym), 6).tolist()}"
    )
    return (
        f"Theorem 2's LMI (25) is infeasible ({status}): C measures only {', '.join(measured)}, "
        f"so the ({un}) block of A - LC equals A's own {np.round(block, 6).tolist()} whatever L is; "
        f"{diag_note}, so Xi2 = (A-LC)+(A-LC)^T, a principal block of (25), cannot be negative "
        f"definite (max eig(Xi2) = {xi2_max:.4g} >= 0). Use the repaired LMI with a free "
        "Lyapunov block P_o on the observer error."
    )
