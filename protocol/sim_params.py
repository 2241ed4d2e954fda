"""The actuator fault models of :mod:`protocol.faults` as the vehicles' ``SIM_*`` parameter writes (pure).

A ground station injects a fault over MAVLink by setting these parameters in order (the last one,
``SIM_FLT_TYPE``, switches the profile on), as one sets ArduPilot's ``SIM_*`` parameters from MAVProxy.
The vehicles read them back into the same :class:`protocol.faults.ActuatorFault`
(``vehicle_sim.model.faults.FaultConfig.from_params``); a test checks the round trip.

* ``SIM_FLT_START = 0`` means "from when the parameters are set": the fault starts when it is injected.
* ``SIM_FLT_T0`` is the vehicle time of the sin^2/cos^2 profile's ``t = 0`` (0 = the vehicle's boot): a
  ground station that wants the paper's phase (``sin^2(pi t / 20)`` with ``t`` from the run's start)
  passes the vehicle time at which its run started.
"""

from __future__ import annotations

from protocol import ardupilot
from protocol.faults import ActuatorFault, FaultKind, Saturation

__all__ = ["clear_params", "fault_params", "saturation_params"]

ParamWrites = list[tuple[str, float]]


def fault_params(fault: ActuatorFault, phase_origin_vehicle_s: float = 0.0) -> ParamWrites:
    """The writes that make a vehicle apply ``fault`` from now on (``fault.start_s`` is not used: the
    caller injects at the start time)."""
    writes: ParamWrites = [
        (ardupilot.SIM_FLT_MU_P, float(fault.rates[0])),
        (ardupilot.SIM_FLT_MU_B, float(fault.rates[1])),
    ]
    if fault.kind == FaultKind.SINCOS:
        writes += [(ardupilot.SIM_FLT_PERIOD, float(fault.half_period_s)),
                   (ardupilot.SIM_FLT_T0, max(0.0, float(phase_origin_vehicle_s)))]
    writes += [(ardupilot.SIM_FLT_START, 0.0), (ardupilot.SIM_FLT_TYPE, float(int(fault.kind)))]
    return writes


def saturation_params(sat: Saturation) -> ParamWrites:
    """The writes of a symmetric saturation (the vehicles clip |P| and |beta|); ValueError otherwise."""
    (p_lo, b_lo), (p_hi, b_hi) = sat.lo, sat.hi
    if p_lo != -p_hi or b_lo != -b_hi:
        raise ValueError(f"the vehicles saturate symmetrically; got P in [{p_lo}, {p_hi}], "
                         f"beta in [{b_lo}, {b_hi}]")
    return [(ardupilot.SIM_SAT_P_MAX, float(p_hi)), (ardupilot.SIM_SAT_B_MAX, float(b_hi)),
            (ardupilot.SIM_SAT_ENABLE, 1.0)]


def clear_params() -> ParamWrites:
    """Every fault and the saturation off."""
    return [(ardupilot.SIM_FLT_TYPE, float(FaultKind.NONE)), (ardupilot.SIM_SAT_ENABLE, 0.0)]
