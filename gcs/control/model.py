"""Fixed-wing UAV plant: the linearized horizontal-plane model of the paper (eq. 3 and 38).

State ``x = [x_m, z_m, v_mps, psi_V_rad]`` (position x and z in m, speed in m/s, heading angle of the
velocity in rad); input ``u = [P_n, beta_B_rad]`` (thrust in N, sideslip in rad); output
``e = [x_m, z_m]``. Pure numpy: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.control import paper
from gcs.control.checks import DimensionError, check_state_space, read_only
from protocol.faults import PAPER_INPUT_BOUNDS

__all__ = [
    "AssumptionError",
    "OperatingPoint",
    "Plant",
    "check_assumption1",
    "check_plant",
    "controllability_matrix",
    "exosystem",
    "fault_input_matrix",
    "linearize",
    "paper_plant",
    "undetectable_modes",
]

# Rank decisions: relative to the largest singular value, as numpy.linalg.matrix_rank does.
_RANK_RTOL = 1e-9


class AssumptionError(ValueError):
    """Assumption 1 of the paper fails: (A, B) controllable, B full column rank, (A, C) detectable."""


@dataclass(frozen=True, eq=False)
class Plant:
    """Continuous-time LTI plant ``x' = A x + B u``, ``e = C x + D u`` (arrays are read-only)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    def __post_init__(self) -> None:
        for name, M in zip("ABCD", check_state_space(self.A, self.B, self.C, self.D), strict=True):
            object.__setattr__(self, name, read_only(M))

    @property
    def n(self) -> int:
        """Number of states."""
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        """Number of inputs."""
        return int(self.B.shape[1])

    @property
    def p(self) -> int:
        """Number of outputs."""
        return int(self.C.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Plant):
            return NotImplemented
        return all(
            a.shape == b.shape and bool(np.array_equal(a, b))
            for a, b in ((self.A, other.A), (self.B, other.B), (self.C, other.C), (self.D, other.D))
        )

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, list[list[float]]]:
        """Plain lists, for JSON."""
        return {k: getattr(self, k).tolist() for k in ("A", "B", "C", "D")}


def check_plant(plant: Any) -> Plant:
    """``plant`` itself, or TypeError naming what came instead of a :class:`Plant`."""
    if not isinstance(plant, Plant):
        raise TypeError(f"plant: expected a gcs.control.model.Plant, got {type(plant).__name__}")
    return plant


def fault_input_matrix(plant: Plant) -> np.ndarray:
    """``B_a = B D_a`` with ``D_a = diag(PAPER_INPUT_BOUNDS)`` (45 N, 1 rad): the normalized additive fault
    ``omega_a = D_a^-1 (u_applied - u_cmd)`` (eq. 8) enters the plant through B_a."""
    bounds = PAPER_INPUT_BOUNDS
    if plant.m != len(bounds):
        raise DimensionError(
            f"plant: the paper's input bounds have {len(bounds)} entries, the plant has m = {plant.m} inputs"
        )
    return plant.B @ np.diag(bounds)


def paper_plant() -> Plant:
    """The linearized model (38) used in the paper's simulations."""
    A = [[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 3.1416], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0101, 0.0]]
    B = [[0.0, 0.0], [0.0, 0.0], [0.1, 0.0], [0.0, 1.0]]
    C = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]
    return Plant(np.array(A), np.array(B), np.array(C), np.zeros((2, 2)))


@dataclass(frozen=True)
class OperatingPoint:
    """Trim point (x0, u0) of eq. (3). Defaults are the paper's: V = 10*pi m/s, P = 10 N, psi_V = 0."""

    mass_kg: float = paper.MASS_KG
    speed_mps: float = paper.SPEED_MPS
    psi_v_rad: float = 0.0
    thrust_n: float = paper.THRUST_N
    beta_rad: float = 0.0
    side_force_n: float = 0.0

    def __post_init__(self) -> None:
        if not (self.mass_kg > 0.0 and math.isfinite(self.mass_kg)):
            raise ValueError(f"mass_kg must be positive and finite, got {self.mass_kg}")
        if not (self.speed_mps > 0.0 and math.isfinite(self.speed_mps)):
            raise ValueError(
                f"speed_mps must be positive and finite (eq. 3 divides by V), got {self.speed_mps}"
            )


def linearize(op: OperatingPoint) -> Plant:
    """Eq. (3) exactly as printed, evaluated at ``op``; C picks (x, z), D = 0.

    ``A = [[0,0,cos psi, -V sin psi], [0,0,-sin psi, -V cos psi], [0,0,0,0], [0,0,(-P beta+Z)/(m V^2),0]]``,
    ``B = [[0,0],[0,0],[1/m,0],[beta/m, P/(m V)]]`` (the printed "B/m" in row 4 read as beta_B/m).

    How (38) differs from (3) at the paper's own operating point (m = 10 kg, V = 10*pi m/s, P = 10 N,
    psi_V = 0, beta = 0):

    - ``A[1,3]``: (3) gives ``-V cos psi = -31.42``; (38) has ``+3.1416`` (sign flipped, and V/10).
    - ``B[3,1]``: (3) gives ``P/(m V) = 0.0318``; (38) has ``1``.
    - ``A[3,2]``: (3) gives ``(-P beta + Z_B)/(m V^2)``, zero without side force; (38)'s ``0.0101``
      needs ``Z_B = 0.0101 * m V^2 ~ 99.7 N`` (``side_force_n``).
    - ``B[2,0] = 1/m = 0.1`` and ``A[0,2] = cos psi = 1`` agree.

    So (38) is not (3) at the stated trim; the paper's simulation uses (38) and so do we by default
    (:func:`paper_plant`); this function serves other operating points.
    """
    m, V, psi = op.mass_kg, op.speed_mps, op.psi_v_rad
    P, beta, Z = op.thrust_n, op.beta_rad, op.side_force_n
    A = np.array(
        [
            [0.0, 0.0, math.cos(psi), -V * math.sin(psi)],
            [0.0, 0.0, -math.sin(psi), -V * math.cos(psi)],
            [0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, (-P * beta + Z) / (m * V**2), 0.0],
        ]
    )
    B = np.array([[0.0, 0.0], [0.0, 0.0], [1.0 / m, 0.0], [beta / m, P / (m * V)]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    return Plant(A, B, C, np.zeros((2, 2)))


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``[B, AB, ..., A^(n-1) B]``."""
    n = A.shape[0]
    blocks = [B]
    for _ in range(n - 1):
        blocks.append(A @ blocks[-1])
    return np.hstack(blocks)


def _rank(M: np.ndarray) -> int:
    if M.size == 0:
        return 0
    s = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(s > _RANK_RTOL * max(1.0, s[0])))


def undetectable_modes(A: np.ndarray, C: np.ndarray) -> list[complex]:
    """Eigenvalues with Re >= 0 that fail the PBH test ``rank [sI - A; C] = n``."""
    n = A.shape[0]
    bad: list[complex] = []
    for s in np.linalg.eigvals(A):
        # Re >= -tol: marginal modes (the integrators of (38)) must be observable too.
        unobservable = _rank(np.vstack([s * np.eye(n) - A, C.astype(complex)])) < n
        if s.real >= -1e-9 and unobservable and not any(abs(s - b) < 1e-6 for b in bad):
            bad.append(complex(s))
    return bad


def check_assumption1(plant: Plant) -> None:
    """Raise :class:`AssumptionError` unless Assumption 1 holds for ``plant``.

    Checks, in order: B full column rank, (A, B) controllable (Kalman rank), (A, C) detectable (PBH
    on eigenvalues with non-negative real part). The message says which one failed and why.
    """
    A, B, C = plant.A, plant.B, plant.C
    problems: list[str] = []
    rb = _rank(B)
    if rb < plant.m:
        problems.append(f"B not full column rank (rank {rb} < m = {plant.m})")
    rc = _rank(controllability_matrix(A, B))
    if rc < plant.n:
        problems.append(f"(A,B) not controllable (controllability matrix rank {rc} < n = {plant.n})")
    bad = undetectable_modes(A, C)
    if bad:
        modes = ", ".join(f"{s.real:.4g}{s.imag:+.4g}j" for s in bad)
        problems.append(f"(A,C) not detectable (unobservable modes with Re >= 0: {modes})")
    if problems:
        raise AssumptionError("Assumption 1 fails: " + "; ".join(problems))


def exosystem(omega_rad_s: float) -> np.ndarray:
    """Circle (Dubins arc) exosystem (9): ``A1 = [[0, -w], [w, 0]]``, w in rad/s (positive = CCW)."""
    w = float(omega_rad_s)
    if not math.isfinite(w):
        raise ValueError(f"omega_rad_s must be finite, got {omega_rad_s}")
    return np.array([[0.0, -w], [w, 0.0]])
