"""Drills as the vehicles' ``SIM_*`` parameter writes (pure: what to write, to whom, when).

A drill is carried out over the same MAVLink link the formation flies on, as one drills an ArduPilot
SITL vehicle by setting its ``SIM_*`` parameters from the ground station:

* ``link_loss``: ``SIM_LINK_CUT_S = duration`` at ``at_s``. The vehicle goes silent from its next step
  and comes back by itself when the time is up: no out-of-band channel is needed to end the drill
  (a silent vehicle cannot be told anything).
* ``fault``: the Tables 1/2 fault profiles (:func:`protocol.sim_params.fault_params`) or the
  saturation (:func:`protocol.sim_params.saturation_params`) at ``at_s``; after ``duration_s`` (if
  given) the faults are cleared (:func:`protocol.sim_params.clear_params`).
* ``clear``: end every drill on the vehicle now (its timed cut, any fault, the saturation). A vehicle
  that is silent at that moment cannot hear it; its timed cut still ends by itself.
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol import ardupilot, sim_params
from protocol.commands import ClearDrill, Drill, FaultDrill, LinkLossDrill
from protocol.faults import ActuatorFault, FaultKind

__all__ = ["DrillStep", "drill_steps"]

ParamWrites = list[tuple[str, float]]

_FAULT_KIND = {"constant": FaultKind.CONSTANT, "sincos": FaultKind.SINCOS, "failure": FaultKind.FAILURE}


@dataclass(frozen=True)
class DrillStep:
    """Write ``writes`` to vehicle ``sysid`` at ``delay_s`` s after the drill was accepted.

    ``phase_origin``: the writes need the vehicle's clock at the moment they are sent (the sin^2/cos^2
    profile's t = 0 is the injection), so the caller rebuilds them with :func:`fault_writes`."""

    delay_s: float
    sysid: int
    writes: tuple[tuple[str, float], ...]
    label: str  # "link_loss", "fault", "fault_end", "clear"
    phase_origin: bool = False


def fault_writes(d: FaultDrill, phase_origin_vehicle_s: float = 0.0) -> ParamWrites:
    """The parameter writes of a fault drill (``phase_origin_vehicle_s``: the vehicle time of the
    sin^2/cos^2 profile's t = 0)."""
    if d.type == "saturation":
        if d.p_max_n is None and d.beta_max_rad is None:
            return [(ardupilot.SIM_SAT_ENABLE, 1.0)]  # the vehicle's SIM_SAT_P_MAX / _B_MAX (45 N, 1 rad)
        writes: ParamWrites = []
        if d.p_max_n is not None:
            writes.append((ardupilot.SIM_SAT_P_MAX, float(d.p_max_n)))
        if d.beta_max_rad is not None:
            writes.append((ardupilot.SIM_SAT_B_MAX, float(d.beta_max_rad)))
        return [*writes, (ardupilot.SIM_SAT_ENABLE, 1.0)]
    kind = _FAULT_KIND[d.type]
    if kind == FaultKind.FAILURE:
        fault = ActuatorFault.failure()
    else:
        fault = ActuatorFault(kind, (float(d.mu_p or 0.0), float(d.mu_b or 0.0)),
                              half_period_s=float(d.period_s or 20.0))
    return sim_params.fault_params(fault, phase_origin_vehicle_s)


def drill_steps(drill: Drill) -> list[DrillStep]:
    """The timed writes that carry out ``drill``, in time order."""
    if isinstance(drill, LinkLossDrill):
        return [DrillStep(drill.at_s, drill.sysid, ((ardupilot.SIM_LINK_CUT_S, float(drill.duration_s)),),
                          "link_loss")]
    if isinstance(drill, FaultDrill):
        steps = [DrillStep(drill.at_s, drill.sysid, tuple(fault_writes(drill)), "fault",
                           phase_origin=drill.type == "sincos")]
        if drill.duration_s is not None:
            steps.append(DrillStep(drill.at_s + drill.duration_s, drill.sysid,
                                   tuple(sim_params.clear_params()), "fault_end"))
        return steps
    if isinstance(drill, ClearDrill):
        writes = ((ardupilot.SIM_LINK_CUT_S, 0.0), (ardupilot.SIM_LINK_CUT, 0.0), *sim_params.clear_params())
        return [DrillStep(0.0, drill.sysid, writes, "clear")]
    raise TypeError(f"unknown drill {type(drill).__name__}")
