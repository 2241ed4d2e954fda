"""A scenario's time schedule (pure): faults, saturation, topology switches, link loss, cuts.

Vehicles are numbered as in the topology: the leader is node 0, followers are ``1..n``.
Faults and saturation may target any vehicle (the leader included); graph events target
followers only. All events take effect at their time ``t >= time_s`` (right-continuous).

* :class:`FaultEvent` - an :class:`protocol.faults.ActuatorFault` on one vehicle, acting from its
  own ``start_s`` (Table 2 scenarios 1, 2, 4);
* :class:`SaturationEvent` - actuator range on a vehicle over ``[start_s, end_s)`` (scenario 3);
* :class:`TopologySwitch` - the follower graph becomes ``topology`` at ``time_s`` (5, 6);
* :class:`LinkLoss` - a follower loses all its links at ``time_s`` (7), ``Topology.without(i)``;
* :class:`NodeCut` - the ground station isolates a follower at ``time_s`` (Fig. 14), also
  ``Topology.without(i)``; it differs from a link loss only in its cause (reported as such).

Link losses and cuts persist across later topology switches (a switch never rewires a node
that is cut off): ``topology_at(t)`` is the latest graph with every node lost or cut by ``t``
removed.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from protocol.faults import NO_FAULT, ActuatorFault, FaultKind, Saturation, fault_rates

if TYPE_CHECKING:  # pragma: no cover
    from gcs.control.topology import Topology


class ScheduleError(ValueError):
    """An inconsistent schedule: unknown vehicle, times out of order, overlapping events."""


def _finite_time(t: float, what: str) -> float:
    if not math.isfinite(t) or t < 0:
        raise ScheduleError(f"{what}: time must be finite and >= 0, got {t}")
    return float(t)


@dataclass(frozen=True)
class FaultEvent:
    vehicle: int
    fault: ActuatorFault

    @property
    def time_s(self) -> float:
        return float(self.fault.start_s)


@dataclass(frozen=True)
class SaturationEvent:
    vehicle: int
    start_s: float = 0.0
    end_s: float = math.inf
    saturation: Saturation = field(default_factory=Saturation)

    def __post_init__(self) -> None:
        _finite_time(self.start_s, f"saturation of vehicle {self.vehicle}")
        if not self.end_s > self.start_s:
            raise ScheduleError(
                f"saturation of vehicle {self.vehicle}: end_s {self.end_s} <= start_s {self.start_s}"
            )

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s


@dataclass(frozen=True)
class TopologySwitch:
    time_s: float
    topology: Any  # gcs.control.topology.Topology


@dataclass(frozen=True)
class LinkLoss:
    time_s: float
    vehicle: int


@dataclass(frozen=True)
class NodeCut:
    time_s: float
    vehicle: int


@dataclass(frozen=True)
class Schedule:
    """The full time schedule of one scenario. Validated on construction.

    ``switches`` must be in ascending time order (strictly); ``link_losses`` and ``cuts`` in
    ascending (non-strict) order; at most one fault and one saturation entry per vehicle.
    """

    n_followers: int
    initial_topology: Any
    faults: tuple[FaultEvent, ...] = ()
    saturations: tuple[SaturationEvent, ...] = ()
    switches: tuple[TopologySwitch, ...] = ()
    link_losses: tuple[LinkLoss, ...] = ()
    cuts: tuple[NodeCut, ...] = ()

    def __post_init__(self) -> None:
        n = self.n_followers
        if n < 1:
            raise ScheduleError(f"n_followers must be >= 1, got {n}")
        for top in (self.initial_topology, *(s.topology for s in self.switches)):
            if int(top.n) != n:
                raise ScheduleError(
                    f"topology {getattr(top, 'name', '?')!r} has {top.n} followers, expected {n}"
                )
        seen: set[int] = set()
        for f in self.faults:
            self._vehicle(f.vehicle, "fault", allow_leader=True)
            _finite_time(f.time_s, f"fault of vehicle {f.vehicle}")
            if f.vehicle in seen:
                raise ScheduleError(f"vehicle {f.vehicle} has more than one fault")
            seen.add(f.vehicle)
        seen = set()
        for s in self.saturations:
            self._vehicle(s.vehicle, "saturation", allow_leader=True)
            if s.vehicle in seen:
                raise ScheduleError(f"vehicle {s.vehicle} has more than one saturation entry")
            seen.add(s.vehicle)
        times = [_finite_time(s.time_s, "topology switch") for s in self.switches]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ScheduleError(f"topology switch times must be strictly ascending, got {times}")
        for name, evs in (("link loss", self.link_losses), ("cut", self.cuts)):
            ts = [_finite_time(e.time_s, name) for e in evs]
            if any(b < a for a, b in itertools.pairwise(ts)):
                raise ScheduleError(f"{name} times must be ascending, got {ts}")
            for e in evs:
                self._vehicle(e.vehicle, name, allow_leader=False)

    def _vehicle(self, v: int, what: str, allow_leader: bool) -> None:
        lo = 0 if allow_leader else 1
        if not (lo <= int(v) <= self.n_followers):
            who = "vehicle" if allow_leader else "follower"
            raise ScheduleError(f"{what}: {who} id {v} outside {lo}..{self.n_followers}")

    # -- queries -----------------------------------------------------------------------------
    @property
    def n_vehicles(self) -> int:
        return self.n_followers + 1

    def removed_at(self, t: float) -> tuple[int, ...]:
        """Followers that lost their links or were cut by time ``t`` (sorted, unique)."""
        out = {e.vehicle for e in self.link_losses if e.time_s <= t}
        out |= {e.vehicle for e in self.cuts if e.time_s <= t}
        return tuple(sorted(out))

    def base_topology_at(self, t: float) -> Any:
        top = self.initial_topology
        for s in self.switches:
            if s.time_s <= t:
                top = s.topology
        return top

    def topology_at(self, t: float) -> Topology:
        top = self.base_topology_at(t)
        for v in self.removed_at(t):
            top = top.without(v)
        return top

    def fault_of(self, vehicle: int) -> ActuatorFault:
        for f in self.faults:
            if f.vehicle == vehicle:
                return f.fault
        return NO_FAULT

    def faults_at(self, t: float) -> tuple[ActuatorFault, ...]:
        """Per vehicle 0..n: its fault if it has started by ``t``, else ``NO_FAULT``."""
        out = []
        for v in range(self.n_vehicles):
            f = self.fault_of(v)
            out.append(f if f.kind != FaultKind.NONE and f.start_s <= t else NO_FAULT)
        return tuple(out)

    def mu_at(self, t: float) -> NDArray[np.float64]:
        """Fault rates ``(n + 1, 2)`` at time ``t`` (zeros where no fault acts)."""
        return np.stack([fault_rates(self.fault_of(v), t) for v in range(self.n_vehicles)])

    def mu_series(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Fault rates on a time grid: ``(T, n + 1, 2)``."""
        return np.stack([fault_rates(self.fault_of(v), t) for v in range(self.n_vehicles)], axis=1)

    def saturation_at(self, t: float) -> tuple[Saturation | None, ...]:
        out: list[Saturation | None] = [None] * self.n_vehicles
        for s in self.saturations:
            if s.active(t):
                out[s.vehicle] = s.saturation
        return tuple(out)

    def failed_at(self, t: float) -> tuple[int, ...]:
        """Vehicles whose actuators have failed (mu = 1 on both channels) at ``t``."""
        mu = self.mu_at(t)
        return tuple(int(v) for v in np.nonzero(np.all(mu >= 1.0, axis=1))[0])

    def breakpoints(self) -> tuple[float, ...]:
        """Times at which the graph or the saturation set changes (sorted, unique)."""
        ts = {s.time_s for s in self.switches} | {e.time_s for e in self.link_losses}
        ts |= {e.time_s for e in self.cuts}
        for s in self.saturations:
            ts.add(s.start_s)
            if math.isfinite(s.end_s):
                ts.add(s.end_s)
        return tuple(sorted(ts))

    def graph_breakpoints(self) -> tuple[float, ...]:
        ts = {s.time_s for s in self.switches} | {e.time_s for e in self.link_losses}
        ts |= {e.time_s for e in self.cuts}
        return tuple(sorted(ts))

    def topologies_visited(self, t_end: float = math.inf) -> tuple[Any, ...]:
        """Every graph the scenario runs on up to ``t_end``, in order (the initial one first)."""
        out = [self.topology_at(0.0)]
        for t in self.graph_breakpoints():
            if t <= t_end:
                out.append(self.topology_at(t))
        return tuple(out)


def build_schedule(
    n_followers: int,
    initial_topology: Any,
    faults: Sequence[FaultEvent] = (),
    saturations: Sequence[SaturationEvent] = (),
    switches: Sequence[TopologySwitch] = (),
    link_losses: Sequence[LinkLoss] = (),
    cuts: Sequence[NodeCut] = (),
) -> Schedule:
    """Convenience constructor that sorts the graph events by time before validation."""
    return Schedule(
        n_followers,
        initial_topology,
        tuple(faults),
        tuple(saturations),
        tuple(sorted(switches, key=lambda s: s.time_s)),
        tuple(sorted(link_losses, key=lambda e: e.time_s)),
        tuple(sorted(cuts, key=lambda e: e.time_s)),
    )
