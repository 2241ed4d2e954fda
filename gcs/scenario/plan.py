"""A scenario file flown live: its events as timed actions of the service (pure).

The offline schedule of a scenario (:func:`gcs.scenario.runs.scenario_schedule`) becomes:

* graph events (Table 2 scenarios 5-7, a Fig. 14 cut): the topology of the moment, applied by the
  service between ticks at the event time (the same :meth:`Schedule.topology_at` the offline run uses);
* actuator faults and saturation (scenarios 1-4): the vehicle's ``SIM_*`` parameters, set over MAVLink
  at the event time (:mod:`protocol.sim_params`), so the fault acts at the vehicle's actuators;
* a link loss (scenario 7): the vehicle's ``SIM_LINK_CUT`` set to 1 at the event time, so it goes silent
  on the wire as well as leaving the graph.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from gcs.control.schedules import Schedule
from gcs.control.topology import Topology
from gcs.scenario.config import ScenarioConfig
from gcs.scenario.runs import scenario_schedule
from protocol import ardupilot
from protocol.faults import ActuatorFault, Saturation

__all__ = ["InjectFault", "InjectSaturation", "ScenarioPlan", "SetParam", "SetTopology", "TimedAction"]


@dataclass(frozen=True)
class SetTopology:
    topology: Topology


@dataclass(frozen=True)
class InjectFault:
    sysid: int
    fault: ActuatorFault


@dataclass(frozen=True)
class InjectSaturation:
    sysid: int
    saturation: Saturation


@dataclass(frozen=True)
class SetParam:
    sysid: int
    name: str
    value: float


Action = SetTopology | InjectFault | InjectSaturation | SetParam


@dataclass(frozen=True)
class TimedAction:
    t_s: float
    action: Action


@dataclass(frozen=True)
class ScenarioPlan:
    """The scenario's actions in time order, for a fleet whose sysids are ``sysids`` (leader first)."""

    scenario: ScenarioConfig
    schedule: Schedule
    actions: tuple[TimedAction, ...]

    @staticmethod
    def build(cfg: ScenarioConfig, sysids: Sequence[int]) -> ScenarioPlan:
        sched = scenario_schedule(cfg)
        if len(sysids) != sched.n_vehicles:
            raise ValueError(f"scenario {cfg.name!r} has {sched.n_vehicles} vehicles (leader + "
                             f"{sched.n_vehicles - 1} followers), the fleet {len(sysids)}")
        acts: list[TimedAction] = []
        for t in sched.graph_breakpoints():
            acts.append(TimedAction(float(t), SetTopology(sched.topology_at(t))))
        for ev in sched.faults:
            acts.append(TimedAction(float(ev.fault.start_s), InjectFault(sysids[ev.vehicle], ev.fault)))
        for sat in sched.saturations:
            acts.append(TimedAction(float(sat.start_s),
                                    InjectSaturation(sysids[sat.vehicle], sat.saturation)))
        for loss in sched.link_losses:
            acts.append(TimedAction(float(loss.time_s),
                                    SetParam(sysids[loss.vehicle], ardupilot.SIM_LINK_CUT, 1.0)))
        acts.sort(key=lambda a: a.t_s)
        return ScenarioPlan(cfg, sched, tuple(acts))

    @property
    def initial_topology(self) -> Topology:
        return self.schedule.topology_at(0.0)

    @property
    def duration_s(self) -> float:
        return float(self.scenario.sim.duration_s)

    @property
    def window_s(self) -> tuple[float, float]:
        t0, t1 = self.scenario.sim.window_s
        return float(t0), float(t1)
