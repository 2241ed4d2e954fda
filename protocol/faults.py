"""Actuator fault models of the paper's Tables 1 and 2, shared by every side.

One definition serves the offline simulator (``gcs/offline``), the simulated vehicles' actuators
(``vehicle_sim/model/faults``) and drills. Pure numpy, no I/O.

The actuator vector is the paper's ``u = [P, beta_B]``: thrust P in newtons and sideslip
beta_B in radians. A multiplicative fault (eq. 7) scales the command by ``1 - mu`` with
``0 <= mu_ii <= 1``; ``mu = 1`` is a failure (Table 1, type 3).

Order of the actuator chain (a choice the paper leaves open, documented here once):
the command is first clipped to the actuator range (saturation, Table 1 type 2), then the
degraded actuator produces ``(1 - mu) * clipped``. With this order a saturated, faulty
actuator never exceeds its range, and the saturation fault rate of Table 1
(``mu = 1 - u_m / u_i``) composes multiplicatively with the fault rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Number of actuator channels: thrust P [N] and sideslip beta_B [rad].
N_INPUTS = 2

#: Table 2, scenario 3: |P| <= 45 N, |beta_B| <= 1 rad. The one definition of the paper's input
#: bounds: the saturation range below and the diagonal of D_a in the H-infinity design (gcs).
PAPER_INPUT_BOUNDS: tuple[float, float] = (45.0, 1.0)
PAPER_SATURATION_LO: tuple[float, float] = (-PAPER_INPUT_BOUNDS[0], -PAPER_INPUT_BOUNDS[1])
PAPER_SATURATION_HI: tuple[float, float] = PAPER_INPUT_BOUNDS


class FaultKind(IntEnum):
    """Fault profile; the integer is also the value of the vehicle's ``SIM_FLT_TYPE`` parameter."""

    NONE = 0
    CONSTANT = 1  # Table 2 scenario 1: mu constant
    SINCOS = 2  # Table 2 scenario 2: mu_P = a sin^2(pi t / T), mu_beta = a cos^2(pi t / T)
    FAILURE = 3  # Table 2 scenario 4: mu = 1 on both channels


class FaultError(ValueError):
    """A fault specification that is out of range."""


@dataclass(frozen=True)
class ActuatorFault:
    """Multiplicative fault profile of one vehicle's actuators.

    ``rates`` is ``(mu_P, mu_beta)`` for CONSTANT and the amplitudes ``(a_P, a_beta)`` for
    SINCOS (the paper's Table 2 uses 0.9 for both). ``half_period_s`` is the T of
    ``sin^2(pi t / T)`` (20 s in the paper). The fault acts from ``start_s`` on (simulation or
    vehicle time, s); the SINCOS phase is measured from ``phase_origin_s`` (0 = absolute time,
    as the paper writes ``sin^2(pi t / 20)``).
    """

    kind: FaultKind = FaultKind.NONE
    rates: tuple[float, float] = (0.0, 0.0)
    half_period_s: float = 20.0
    start_s: float = 0.0
    phase_origin_s: float = 0.0

    def __post_init__(self) -> None:
        if len(self.rates) != N_INPUTS:
            raise FaultError(f"rates must have {N_INPUTS} entries (mu_P, mu_beta), got {len(self.rates)}")
        for name, r in zip(("mu_P", "mu_beta"), self.rates, strict=True):
            if not (0.0 <= r <= 1.0) or not math.isfinite(r):
                raise FaultError(f"{name} must lie in [0, 1], got {r}")
        if not (self.half_period_s > 0.0 and math.isfinite(self.half_period_s)):
            raise FaultError(f"half_period_s must be > 0, got {self.half_period_s}")
        if not math.isfinite(self.start_s):
            raise FaultError(f"start_s must be finite, got {self.start_s}")

    @staticmethod
    def constant(mu_p: float, mu_beta: float, start_s: float = 0.0) -> ActuatorFault:
        return ActuatorFault(FaultKind.CONSTANT, (mu_p, mu_beta), start_s=start_s)

    @staticmethod
    def sincos(amplitude: float = 0.9, half_period_s: float = 20.0, start_s: float = 0.0) -> ActuatorFault:
        return ActuatorFault(FaultKind.SINCOS, (amplitude, amplitude), half_period_s, start_s)

    @staticmethod
    def failure(start_s: float = 0.0) -> ActuatorFault:
        return ActuatorFault(FaultKind.FAILURE, (1.0, 1.0), start_s=start_s)


NO_FAULT = ActuatorFault()


@dataclass(frozen=True)
class Saturation:
    """Actuator range ``lo <= u <= hi`` per channel (N, rad). ``None`` bounds mean unlimited."""

    lo: tuple[float, float] = PAPER_SATURATION_LO
    hi: tuple[float, float] = PAPER_SATURATION_HI

    def __post_init__(self) -> None:
        if len(self.lo) != N_INPUTS or len(self.hi) != N_INPUTS:
            raise FaultError("saturation bounds must have 2 entries (P, beta)")
        for name, lo, hi in zip(("P", "beta"), self.lo, self.hi, strict=True):
            if not lo < hi:
                raise FaultError(f"saturation of {name}: lower bound {lo} must be below upper bound {hi}")

    @staticmethod
    def symmetric(p_max_n: float, beta_max_rad: float) -> Saturation:
        return Saturation((-p_max_n, -beta_max_rad), (p_max_n, beta_max_rad))


def fault_rates(fault: ActuatorFault, t_s: ArrayLike) -> NDArray[np.float64]:
    """Diagonal of mu at time(s) ``t_s``: shape ``t.shape + (2,)``, each entry in [0, 1]."""
    t = np.asarray(t_s, dtype=float)
    out = np.zeros((*t.shape, N_INPUTS))
    if fault.kind == FaultKind.NONE:
        return out
    active = (t >= fault.start_s)[..., None]
    if fault.kind == FaultKind.CONSTANT:
        mu = np.broadcast_to(np.asarray(fault.rates), out.shape)
    elif fault.kind == FaultKind.FAILURE:
        mu = np.ones(out.shape)
    else:  # SINCOS
        phase = np.pi * (t - fault.phase_origin_s) / fault.half_period_s
        mu = np.stack([fault.rates[0] * np.sin(phase) ** 2, fault.rates[1] * np.cos(phase) ** 2], axis=-1)
    return np.where(active, mu, 0.0)


def saturate(u: ArrayLike, sat: Saturation | None) -> NDArray[np.float64]:
    """Clip ``u[..., 2]`` to the actuator range; identity when ``sat`` is None."""
    arr = np.asarray(u, dtype=float)
    if sat is None:
        return arr.copy()
    return np.clip(arr, np.asarray(sat.lo), np.asarray(sat.hi))


def apply_actuator(
    u_cmd: ArrayLike, mu: ArrayLike, sat: Saturation | None = None
) -> NDArray[np.float64]:
    """Actuator output ``(1 - mu) * sat(u_cmd)`` for commands ``u_cmd[..., 2]`` and rates ``mu[..., 2]``.

    Vectorized: ``u_cmd`` and ``mu`` broadcast (e.g. scenarios x vehicles x 2).
    """
    mu_arr = np.asarray(mu, dtype=float)
    return (1.0 - mu_arr) * saturate(u_cmd, sat)


def actuate(
    fault: ActuatorFault, u_cmd: ArrayLike, t_s: float, sat: Saturation | None = None
) -> NDArray[np.float64]:
    """One vehicle's actuator at time ``t_s``: the convenience form of :func:`apply_actuator`."""
    return apply_actuator(u_cmd, fault_rates(fault, t_s), sat)


def additive_fault(u_cmd: ArrayLike, u_applied: ArrayLike, bounds: ArrayLike) -> NDArray[np.float64]:
    """The paper's additive fault ``omega_a = D_a^-1 (u_applied - u_cmd)`` (eq. 8), per channel.

    ``bounds`` is the diagonal of D_a (|u| bounds: 45 N, 1 rad in the paper). Useful to check
    that a scenario keeps ``|omega_a| < 1``, the premise of the H-infinity design.
    """
    return (np.asarray(u_applied, float) - np.asarray(u_cmd, float)) / np.asarray(bounds, float)
