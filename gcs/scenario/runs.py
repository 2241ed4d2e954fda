"""A scenario turned into runs: its schedule (faults, saturation, topology switches, link losses,
cuts), its formation vectors, its gains (the design cache, or the config's) and the plain arrays one
run needs (:class:`RunSetup`). Used alike by the offline simulator (``gcs.offline.simulator``), the
live plan (``gcs.scenario.plan``) and ``gcs compare``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control.law import check_formation
from gcs.control.schedules import (
    FaultEvent,
    LinkLoss,
    NodeCut,
    SaturationEvent,
    Schedule,
    TopologySwitch,
    build_schedule,
)
from gcs.scenario.config import Method, ScenarioConfig
from protocol.faults import ActuatorFault, Saturation

F64 = NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# topology helpers
# --------------------------------------------------------------------------------------------
def follower_graph(top: Any) -> F64:
    """``H = L + Delta`` as an ``(n, n)`` array over all followers; isolated ones get zero rows/cols."""
    n = int(top.n)
    h = np.asarray(top.H(), dtype=float)
    isolated = {int(i) for i in getattr(top, "isolated", ())}
    if h.shape == (n, n):
        out = h.copy()
    else:
        act = [int(i) - 1 for i in top.active()]
        if h.shape != (len(act), len(act)):
            raise ValueError(
                f"topology {getattr(top, 'name', '?')}: H has shape {h.shape}, expected ({n}, {n})"
            )
        out = np.zeros((n, n))
        out[np.ix_(act, act)] = h
    for i in isolated:
        out[i - 1, :] = 0.0
        out[:, i - 1] = 0.0
    return out


def active_eigenvalues(top: Any) -> F64:
    """Eigenvalues of H over the followers still in the graph."""
    h = follower_graph(top)
    isolated = {int(i) for i in getattr(top, "isolated", ())}
    act = [k for k in range(int(top.n)) if (k + 1) not in isolated]
    return np.asarray(np.linalg.eigvalsh(h[np.ix_(act, act)])) if act else np.zeros(0)


def make_topology(name: str, n: int) -> Any:
    from gcs.control import topology

    return topology.full(n) if name == "full" else topology.line(n)


# --------------------------------------------------------------------------------------------
# scenario -> schedule, formation, gains
# --------------------------------------------------------------------------------------------
def scenario_schedule(cfg: ScenarioConfig) -> Schedule:
    """Table 2 codes and fault settings -> :class:`Schedule`."""
    n = cfg.formation.n_followers
    f = cfg.faults
    targets = list(f.faulted_followers) + ([0] if f.leader_faulted else [])
    codes = set(cfg.table2)
    fault: ActuatorFault | None = None
    if 1 in codes:
        fault = ActuatorFault.constant(f.constant_mu[0], f.constant_mu[1], start_s=f.start_s)
    elif 2 in codes:
        fault = ActuatorFault.sincos(f.sincos_amplitude, f.sincos_half_period_s, start_s=f.start_s)
    elif 4 in codes:
        fault = ActuatorFault.failure(start_s=f.start_s)
    faults = [FaultEvent(v, fault) for v in targets] if fault is not None else []
    sats: list[SaturationEvent] = []
    if 3 in codes:
        s0 = f.start_s if f.saturation_start_s is None else f.saturation_start_s
        sat = Saturation(tuple(f.saturation_lo), tuple(f.saturation_hi))  # type: ignore[arg-type]
        sats = [SaturationEvent(v, s0, math.inf, sat) for v in targets]
    start = cfg.start_topology()
    switches: list[TopologySwitch] = []
    if 5 in codes:
        start = cfg.initial_topology or "full"
        switches.append(TopologySwitch(f.topology_event_s, make_topology("line", n)))
    elif 6 in codes:
        start = cfg.initial_topology or "line"
        switches.append(TopologySwitch(f.topology_event_s, make_topology("full", n)))
    losses = [LinkLoss(f.topology_event_s, f.link_loss_follower)] if 7 in codes else []
    cuts = [NodeCut(f.cut_s, f.cut_follower)] if f.cut_follower is not None else []
    return build_schedule(n, make_topology(start, n), faults, sats, switches, losses, cuts)


def formation_vectors(cfg: ScenarioConfig) -> F64:
    n = cfg.formation.n_followers
    if cfg.formation.h is not None:
        return np.asarray(cfg.formation.h, dtype=float)
    s = cfg.formation.spacing_m
    return np.array([[s * i, s * i, 0.0, 0.0] for i in range(1, n + 1)])


def _observer_gain(poles: tuple[float, ...] | None) -> F64:
    from gcs.control.design.design_cache import cached_observer_design
    from gcs.control.model import paper_plant

    return cached_observer_design(paper_plant(), poles).L


def _frftc_gain(gain_l: F64, interval: tuple[float, float]) -> tuple[F64, dict[str, Any]]:
    from gcs.control.design.design_cache import cached_frftc_design
    from gcs.control.design.designs import DesignError
    from gcs.control.model import paper_plant

    design = cached_frftc_design(paper_plant(), gain_l, interval)
    if not design.ok:
        raise DesignError(
            f"FRFTC synthesis failed on lambda in [{interval[0]:g}, {interval[1]:g}]: status "
            f"{design.status!r}, ok {design.ok}; the gain cannot be simulated"
        )
    info = {"gamma": float(design.gamma), "status": str(design.status), "lambda_interval": list(interval)}
    return design.K, info


def _flqr_gain(eps_min: float) -> tuple[F64, dict[str, Any]]:
    from gcs.control.design.design_cache import cached_flqr_design
    from gcs.control.design.designs import DesignError
    from gcs.control.model import paper_plant

    design = cached_flqr_design(paper_plant(), eps_min)
    if not design.ok:  # e.g. a failed Riccati solve: NaN gains must never be simulated
        raise DesignError(
            f"FLQR design failed for eps_min = {eps_min:g}: status {design.status!r}; "
            "the gain cannot be simulated"
        )
    return design.K, {"eps_min": eps_min}


def design_gains(cfg: ScenarioConfig, method: Method, schedule: Schedule) -> tuple[F64, F64, dict[str, Any]]:
    """``(K, L, info)`` for one run; explicit config gains override synthesis. Synthesized gains
    come from the design cache (read-only arrays); a failed design raises DesignError."""
    ctl = cfg.control
    if ctl.L is not None:
        gain_l = np.asarray(ctl.L, dtype=float)
    else:
        gain_l = _observer_gain(None if ctl.observer_poles is None else tuple(ctl.observer_poles))
    eigs = np.concatenate([active_eigenvalues(t) for t in schedule.topologies_visited(cfg.sim.duration_s)])
    info: dict[str, Any] = {"eigenvalues_min": float(eigs.min()), "eigenvalues_max": float(eigs.max())}
    if ctl.K is not None:
        info["K_source"] = "config"
        return np.asarray(ctl.K, dtype=float), gain_l, info
    if method == Method.FRFTC:
        lo, hi = ctl.lambda_interval
        k, extra = _frftc_gain(gain_l, (lo, hi))
        extra["covers"] = bool(eigs.min() >= lo - 1e-9 and eigs.max() <= hi + 1e-9)
    else:
        # rounded so that scenarios on the same graphs share one cached design
        k, extra = _flqr_gain(round(float(eigs.min()), 12))
    info.update(extra, K_source=method.value)
    return k, gain_l, info


# --------------------------------------------------------------------------------------------
# runs
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RunSetup:
    """Everything one run needs, as plain arrays."""

    scenario: ScenarioConfig
    method: Method
    schedule: Schedule
    K: F64
    L: F64
    X: F64
    U: F64
    A1: F64
    h: F64
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"{self.method.value} {self.scenario.name}"


def prepare_run(cfg: ScenarioConfig, method: Method) -> RunSetup:
    from gcs.control import model
    from gcs.control.design.regulator import leader_reference

    plant = model.paper_plant()
    sched = scenario_schedule(cfg)
    h = formation_vectors(cfg)
    check_formation(plant, h)
    k, gain_l, info = design_gains(cfg, method, sched)
    ref = leader_reference(plant, cfg.control.omega_rad_s)
    a1 = np.asarray(model.exosystem(cfg.control.omega_rad_s), dtype=float)
    return RunSetup(
        cfg, method, sched, k, gain_l, np.asarray(ref.X, float), np.asarray(ref.U, float), a1, h, info
    )


def prepare_runs(scenarios: Sequence[ScenarioConfig]) -> list[RunSetup]:
    """Every (scenario, method) run, designed and ready to check or simulate."""
    return [prepare_run(cfg, m) for cfg in scenarios for m in cfg.methods]

