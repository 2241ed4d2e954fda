"""Regulator equations (10)/(27) and the leader's circle reference (X, U).

Pure: numpy (and the standard library).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gcs.control.checks import DimensionError, check_matrix, check_square
from gcs.control.design.designs import RegulatorSolution
from gcs.control.model import Plant, check_plant, exosystem

__all__ = ["leader_reference", "regulator_equations", "regulator_for_eigenvalue"]

_REG_TOL = 1e-8


def regulator_equations(plant: Plant, A1: Any, E: Any, F: Any) -> RegulatorSolution:
    """Solve (10): ``X A1 = A X + B U + E``, ``0 = C X + D U + F`` for X (n, q), U (m, q).

    One linear system in (vec X, vec U) via Kronecker products (column-major vec):
    ``(A1^T (x) I - I (x) A) vec X - (I (x) B) vec U = vec E`` and
    ``(I (x) C) vec X + (I (x) D) vec U = -vec F``. Least squares, then ValueError if the residual
    exceeds 1e-8 (relative): no solution (e.g. a transmission zero at an eigenvalue of A1).
    """
    plant = check_plant(plant)
    n, m, p = plant.n, plant.m, plant.p
    A1a = check_square("A1", A1)
    q = A1a.shape[0]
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
    plant = check_plant(plant)
    lam = float(lam)
    if not (math.isfinite(lam) and lam != 0.0):
        raise ValueError(f"lam must be a finite nonzero eigenvalue of H, got {lam}")
    A1a = check_square("A1", A1)
    Fa = np.zeros((plant.p, A1a.shape[0])) if F is None else F
    scaled = Plant(plant.A, lam * plant.B, plant.C, lam * plant.D)
    return regulator_equations(scaled, A1a, E, Fa)


def leader_reference(plant: Plant, omega_rad_s: float) -> RegulatorSolution:
    """Leader on the circle: exosystem ``v = [r_x, r_z]``, ``v' = A1 v`` (A1 = exosystem(w)), E = 0,
    F = -I (so e = C x - r). Then ``x_ref = X v`` and ``u_ref = U v``; for (38) ``X[0:2] = I``."""
    plant = check_plant(plant)
    if plant.p != 2:
        raise DimensionError(f"plant: the circle reference needs p = 2 outputs (x, z), got p = {plant.p}")
    A1 = exosystem(omega_rad_s)
    return regulator_equations(plant, A1, np.zeros((plant.n, 2)), -np.eye(2))
