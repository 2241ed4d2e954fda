"""Benchmark: the live loop's measured gain from a vehicle's tracking error to the formation error.

README "The live loop" states this figure instead of the paper's gamma: the paper's H-infinity level
bounds the formation error against a disturbance at the plant's input in model (38), but in the live
loop the vehicle flies its own GUIDED loop and what reaches the formation is each vehicle's *tracking*
error (where it is minus where its setpoint says). Measured here, in this process: the live controller
(gcs.control.formation.FormationController with the service's acceleration limits, full graph, 50 Hz)
and five of the fleet's own vehicles (vehicle_sim SimVehicle: nonlinear model, GUIDED tracker, 100 Hz).
Follower 2 (sysid 3) flies its setpoint displaced east by ``d(t) = 2 m sin(2 pi f t)`` (f = 0: a constant
2 m); its measured tracking error is ``e = y - setpoint``. Per frequency, over 3 periods (at least
20 s) after a 10 s settle: ``self`` = ||its own formation error||_2 / ||e||_2 and ``others`` = ||the
other four vehicles' formation errors||_2 / ||e||_2 (L2 over time, all stacked).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from gcs.control import model
from gcs.control.design.design_cache import default_design
from gcs.control.design.regulator import leader_reference
from gcs.control.formation import FormationController
from gcs.control.setpoint import AccelLimits
from gcs.control.topology import full

DT, OMEGA, RADIUS, AMP_M = 0.02, math.pi / 20, 200.0, 2.0
FREQS_HZ = (0.0, 0.02, 0.05, 0.1, 0.2, 0.5)
J = 2  # follower 2 = vehicle index 2 (sysid 3)


def _fly(freq_hz: float, amp_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(tracking error of vehicle J (ticks, 2), formation errors (ticks, V, 2)) after the settle."""
    from vehicle_sim.model.dynamics import PlaneState
    from vehicle_sim.model.vehicle import Setpoint, SimVehicle

    plant = model.paper_plant()
    design, obs = default_design()
    ref = leader_reference(plant, OMEGA)
    h = np.array([[10.0 * i, 10.0 * i, 0.0, 0.0] for i in range(1, 5)])
    ctl = FormationController(plant, K=design.K, L=obs.L, X=ref.X, U=ref.U, A1=model.exosystem(OMEGA), h=h,
                              H=full(4).H(), dt_s=DT, accel_limits=AccelLimits())
    planes = [SimVehicle(i + 1, initial=PlaneState(RADIUS + (h[i - 1, 0] if i else 0.0),
                                                  h[i - 1, 1] if i else 0.0, 100.0, RADIUS * OMEGA,
                                                  -math.pi / 2)) for i in range(5)]

    def measure() -> tuple[np.ndarray, np.ndarray]:
        st = [v.state for v in planes]
        return (np.array([[s.north_m, s.east_m] for s in st]),
                np.array([[s.speed_mps * math.cos(s.psi_v_rad), -s.speed_mps * math.sin(s.psi_v_rad)]
                          for s in st]))

    pos, vel = measure()
    ctl.start(pos, vel, np.array([RADIUS, 0.0]))
    settle = round(10.0 / DT)
    span = round(max(20.0, 3.0 / freq_hz if freq_hz > 0 else 20.0) / DT)
    track = np.empty((span, 2))
    errs = np.empty((span, 5, 2))
    w = 2.0 * math.pi * freq_hz
    for k in range(settle + span):
        t = k * DT
        pos, _ = measure()
        out = ctl.step(pos, np.ones(5, bool))
        if k >= settle:
            track[k - settle] = pos[J] - out.sp_pos[J]
            errs[k - settle] = out.error
        on = k >= settle // 2  # the displacement starts half-way into the settle
        d = amp_m * (math.sin(w * t) if freq_hz > 0 else 1.0) if on else 0.0
        dd = amp_m * w * math.cos(w * t) if (on and freq_hz > 0) else 0.0
        for i, v in enumerate(planes):
            (pn, pe), (vn, ve), (an, ae) = (map(float, a[i]) for a in (out.sp_pos, out.sp_vel, out.sp_acc))
            if i == J:
                pe, ve = pe + d, ve + dd
            v.on_setpoint(Setpoint((pn, pe, -100.0), (vn, ve, 0.0), (an, ae, 0.0)), t)
        for sub in (1, 2):
            for v in planes:
                v.step(t + sub * 0.01, 0.01)
    return track, errs


def _l2(x: np.ndarray) -> float:
    return float(math.sqrt(np.sum(np.square(x)) * DT))


def gains(freqs: tuple[float, ...] = FREQS_HZ) -> dict[str, Any]:
    base_track, base_err = _fly(0.0, 0.0)
    rows = []
    for f in freqs:
        track, errs = _fly(f, AMP_M)
        n = min(track.shape[0], base_track.shape[0])
        de = errs[:n] - base_err[:n]
        e = _l2(track[:n] - base_track[:n])
        others = [i for i in range(5) if i != J]
        rows.append({"f_hz": f, "tracking_l2": round(e, 3), "self": round(_l2(de[:, J]) / e, 3),
                     "others": round(_l2(de[:, others]) / e, 3)})
    return {"rows": rows, "max_others": max(r["others"] for r in rows),
            "max_self": max(r["self"] for r in rows), "amplitude_m": AMP_M, "vehicle": "follower 2 (sysid 3)"}


def run() -> dict[str, Any]:
    return {"tracking_to_formation_gain": gains()}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
