"""SIM_* fault parameters -> the shared actuator fault models of :mod:`protocol.faults` (pure).

Mapping (Table 1/2 of the paper):

* ``SIM_FLT_TYPE`` = :class:`protocol.faults.FaultKind`: 0 none, 1 constant ``(SIM_FLT_MU_P, SIM_FLT_MU_B)``,
  2 ``mu_P = SIM_FLT_MU_P sin^2(pi t / SIM_FLT_PERIOD)``, ``mu_beta = SIM_FLT_MU_B cos^2(...)``,
  3 failure (mu = 1 on both channels, the rates are ignored).
* ``SIM_FLT_START`` (s, vehicle time): the fault acts from that time on. ``0`` means "from now": the
  start is the vehicle time at which the fault configuration was (re)built, i.e. when a ``SIM_FLT_*``
  parameter was last set (or the vehicle was created with a fault configured). The sin^2 phase is
  measured from ``SIM_FLT_T0`` (vehicle time; 0 = the vehicle's boot time ``boot_s``), the t = 0 of the
  paper's ``sin^2(pi t / 20)``: a ground station passes the vehicle time at which its run started.
* ``SIM_SAT_ENABLE`` = 1: ``Saturation.symmetric(SIM_SAT_P_MAX, SIM_SAT_B_MAX)``, applied before the fault
  (protocol.faults' actuator chain: ``(1 - mu) * sat(u)``), independent of the fault type.
* ``SIM_LINK_CUT`` = 1: the communication fault (Table 1 type 4); carried as a flag for the endpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from protocol import ardupilot
from protocol.faults import NO_FAULT, ActuatorFault, FaultKind, Saturation, actuate, fault_rates
from vehicle_sim.model.dynamics import ActuatorCommand

__all__ = ["FAULT_PARAM_NAMES", "FaultConfig", "apply", "apply_reference", "rates_scalar"]

#: Parameters whose change rebuilds the fault configuration.
FAULT_PARAM_NAMES: frozenset[str] = frozenset(
    {ardupilot.SIM_FLT_TYPE, ardupilot.SIM_FLT_MU_P, ardupilot.SIM_FLT_MU_B, ardupilot.SIM_FLT_PERIOD,
     ardupilot.SIM_FLT_START, ardupilot.SIM_FLT_T0, ardupilot.SIM_SAT_ENABLE,
     ardupilot.SIM_SAT_P_MAX, ardupilot.SIM_SAT_B_MAX, ardupilot.SIM_LINK_CUT}
)


class _ParamSource(Protocol):
    def get(self, name: str) -> float: ...


@dataclass(frozen=True)
class FaultConfig:
    """The actuator fault, the saturation (None = unlimited) and the link-cut flag of one vehicle."""

    fault: ActuatorFault = NO_FAULT
    saturation: Saturation | None = None
    link_cut: bool = False

    @staticmethod
    def from_params(params: _ParamSource, now_s: float = 0.0, boot_s: float = 0.0) -> FaultConfig:
        """From SIM_* values; ``now_s`` resolves SIM_FLT_START = 0, ``boot_s`` = sin^2 phase origin."""
        kind = FaultKind(int(params.get(ardupilot.SIM_FLT_TYPE)))
        start = float(params.get(ardupilot.SIM_FLT_START))
        start_s = now_s if start == 0.0 else start
        mu_p = float(params.get(ardupilot.SIM_FLT_MU_P))
        mu_b = float(params.get(ardupilot.SIM_FLT_MU_B))
        if kind == FaultKind.NONE:
            fault = NO_FAULT
        elif kind == FaultKind.FAILURE:
            fault = ActuatorFault.failure(start_s=start_s)
        else:
            t0 = float(params.get(ardupilot.SIM_FLT_T0))
            fault = ActuatorFault(
                kind, (mu_p, mu_b), half_period_s=float(params.get(ardupilot.SIM_FLT_PERIOD)),
                start_s=start_s, phase_origin_s=t0 if t0 > 0.0 else boot_s,
            )
        sat = None
        if int(params.get(ardupilot.SIM_SAT_ENABLE)) == 1:
            p_max = float(params.get(ardupilot.SIM_SAT_P_MAX))
            sat = Saturation.symmetric(p_max, float(params.get(ardupilot.SIM_SAT_B_MAX)))
        return FaultConfig(fault, sat, int(params.get(ardupilot.SIM_LINK_CUT)) == 1)

    def rates(self, t_s: float) -> tuple[float, float]:
        """(mu_P, mu_beta) at vehicle time ``t_s``."""
        mu = fault_rates(self.fault, t_s)
        return float(mu[0]), float(mu[1])

    @property
    def active_kind(self) -> FaultKind:
        return self.fault.kind


def rates_scalar(fault: ActuatorFault, t_s: float) -> tuple[float, float]:
    """(mu_P, mu_beta) of :func:`protocol.faults.fault_rates` for one time, in plain floats."""
    kind = fault.kind
    if kind == FaultKind.NONE or t_s < fault.start_s:
        return 0.0, 0.0
    if kind == FaultKind.CONSTANT:
        return float(fault.rates[0]), float(fault.rates[1])
    if kind == FaultKind.FAILURE:
        return 1.0, 1.0
    phase = math.pi * (t_s - fault.phase_origin_s) / fault.half_period_s
    s, c = math.sin(phase), math.cos(phase)
    return float(fault.rates[0]) * s * s, float(fault.rates[1]) * c * c


def apply(cfg: FaultConfig, cmd: ActuatorCommand, t_s: float) -> ActuatorCommand:
    """The actuator output at ``t_s``: ``(1 - mu(t)) * sat(cmd)`` (protocol.faults.actuate).

    Evaluated in plain floats (this runs every physics step of every vehicle); the same chain as
    :func:`protocol.faults.actuate`, which the tests check it against.
    """
    sat = cfg.saturation
    if cfg.fault.kind == FaultKind.NONE and sat is None:
        return cmd
    p, b = float(cmd.thrust_n), float(cmd.beta_rad)
    if sat is not None:
        (p_lo, b_lo), (p_hi, b_hi) = sat.lo, sat.hi
        p = p_lo if p < p_lo else p_hi if p > p_hi else p
        b = b_lo if b < b_lo else b_hi if b > b_hi else b
    mu_p, mu_b = rates_scalar(cfg.fault, t_s)
    return ActuatorCommand((1.0 - mu_p) * p, (1.0 - mu_b) * b)


def apply_reference(cfg: FaultConfig, cmd: ActuatorCommand, t_s: float) -> ActuatorCommand:
    """:func:`apply` through the shared vectorized model (protocol.faults.actuate), for checks."""
    u = actuate(cfg.fault, cmd.as_array(), t_s, cfg.saturation)
    return ActuatorCommand(float(u[0]), float(u[1]))
