"""Result types of the gain synthesis: the FRFTC design, the Theorem 2 diagnosis, FLQR, the observer
gain and the regulator equations.

Every result is a frozen dataclass whose arrays are read-only copies, so a design handed out by the
design cache (``gcs.control.design.design_cache``) can be shared between threads and cannot be altered by a
caller (``design.K[0, 0] = 1`` raises ValueError). A failed synthesis is a result too (status, NaN
matrices), never an exception; :class:`DesignError` is for the caller that tries to use one.
Pure numpy.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.control.checks import read_only
from gcs.control.design.gain_bound import GainBound
from gcs.control.design.hinf import HINF_RTOL

__all__ = [
    "DesignError",
    "FlqrDesign",
    "FrftcDesign",
    "ObserverDesign",
    "PaperLmiDiagnosis",
    "RecheckPoint",
    "RegulatorSolution",
    "SolverStats",
]


class DesignError(RuntimeError):
    """A design that did not succeed (solver status, Riccati failure) was about to be used."""


def _freeze(obj: object, *names: str) -> None:
    for name in names:
        object.__setattr__(obj, name, read_only(getattr(obj, name)))


def finite_or_none(x: float) -> float | None:
    """JSON has no NaN/inf: non-finite numbers become None."""
    return float(x) if math.isfinite(x) else None


def matrix_json(M: np.ndarray) -> list[list[float | None]]:
    return [[finite_or_none(float(v)) for v in row] for row in np.atleast_2d(M)]


@dataclass(frozen=True)
class SolverStats:
    """What the conic solver reported. ``setup_time_s``: cvxpy's parameter mapping + interface."""

    solver: str
    status: str
    solve_time_s: float
    setup_time_s: float
    iterations: int | None

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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
            "lmi_max_eig": finite_or_none(self.lmi_max_eig),
            "max_real_pole": finite_or_none(self.max_real_pole),
            "hinf_norm": finite_or_none(self.hinf_norm),
        }


@dataclass(frozen=True, eq=False)
class FrftcDesign:
    """Result of ``synthesize_frftc``. Only ``status == "optimal"`` counts; then check :attr:`ok`.

    ``gamma``: certified bound on the H-inf norm from the normalized fault ``omega_a`` to the output
    error e (m per unit fault) for every lam in ``lambda_interval``. On failure K, Y, W, Y_o are NaN.
    ``L`` is the observer gain the certificate was computed with; ``margin`` the LMI strictness.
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
    L: np.ndarray
    margin: float

    def __post_init__(self) -> None:
        _freeze(self, "K", "Y", "W", "Y_o", "L")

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
            "K": matrix_json(self.K),
            "gamma": finite_or_none(self.gamma),
            "lambda_interval": [self.lambda_interval[0], self.lambda_interval[1]],
            "status": self.status,
            "ok": self.ok,
            "solve_time_s": self.stats.solve_time_s,
            "stats": self.stats.to_json(),
            "gain_bound": self.gain_bound.to_json(),
            "lmi_max_eig": [finite_or_none(e) for e in self.lmi_max_eig],
            "margin": self.margin,
            "L": matrix_json(self.L),
            "recheck": [r.to_json() for r in self.recheck],
        }


@dataclass(frozen=True)
class PaperLmiDiagnosis:
    """Outcome of Theorem 2's LMI (25) as printed.

    ``unmeasured_block``: the block of ``A - LC`` on the states C does not measure (for (38) the
    (v, psi_V) block ``[[0, 0], [0.0101, 0]]``), which no L can change.
    """

    status: str
    feasible: bool
    reason: str
    xi2_eigs: tuple[float, ...]
    unmeasured_block: tuple[tuple[float, ...], ...]


@dataclass(frozen=True, eq=False)
class FlqrDesign:
    """FLQR baseline: ``K = -B^T Q`` with ``A^T Q + Q A - 2 eps Q B B^T Q + eps I < 0``.

    ``status``: ``"optimal"`` (residual < 0, Q > 0), ``"inaccurate"``, or ``"riccati_failed: ..."``
    (then K and Q are NaN).
    """

    K: np.ndarray
    Q: np.ndarray
    eps_min: float
    residual_max_eig: float
    status: str

    def __post_init__(self) -> None:
        _freeze(self, "K", "Q")

    @property
    def ok(self) -> bool:
        return self.status == "optimal"


@dataclass(frozen=True, eq=False)
class ObserverDesign:
    """Luenberger gain of (13)-(14): eig(A - L C) = poles (1/s)."""

    L: np.ndarray
    poles: tuple[complex, ...]
    method: str

    def __post_init__(self) -> None:
        _freeze(self, "L")


@dataclass(frozen=True, eq=False)
class RegulatorSolution:
    """Solution of ``X A1 = A X + B U + E``, ``0 = C X + D U + F``; residual: max abs entry."""

    X: np.ndarray
    U: np.ndarray
    residual: float

    def __post_init__(self) -> None:
        _freeze(self, "X", "U")
