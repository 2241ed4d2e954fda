"""The reference-model bound (anti-windup, ``max_reference_gap``) of gcs.control.formation against the
vehicle model.

A follower 120 m behind its slot with a 90 deg heading error (a vehicle that rejoins after a link
loss) cannot follow the law's linear response: airspeed and bank are bounded. Without the bound the
reference model winds up and the vehicle ends in a limit cycle of about +-100 m; with it the vehicle
settles. The vehicles are the simulator's own (vehicle_sim.model.vehicle.SimVehicle, GUIDED tracker, 100 Hz
physics) fed the controller's setpoints at 50 Hz in this process.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.control import model
from gcs.control.design.design_cache import default_design
from gcs.control.design.regulator import leader_reference
from gcs.control.formation import FormationController
from gcs.control.topology import full

DT, OMEGA, RADIUS = 0.02, math.pi / 20, 200.0


def _fly(gap: tuple[float, float] | None, seconds: float = 60.0) -> np.ndarray:
    """|error| of follower 4 per tick."""
    from vehicle_sim.model.dynamics import PlaneState
    from vehicle_sim.model.vehicle import Setpoint, SimVehicle

    plant = model.paper_plant()
    design, obs = default_design()
    ref = leader_reference(plant, OMEGA)
    h = np.array([[10.0 * i, 10.0 * i, 0.0, 0.0] for i in range(1, 5)])
    ctl = FormationController(plant, K=design.K, L=obs.L, X=ref.X, U=ref.U, A1=model.exosystem(OMEGA), h=h,
                              H=full(4).H(), dt_s=DT, max_reference_gap=gap)
    planes = []
    for i in range(5):
        p = np.array([RADIUS, 0.0]) + (h[i - 1, :2] if i else 0.0)
        psi = -math.pi / 2  # flying east on the circle
        if i == 4:
            p, psi = p + np.array([0.0, -120.0]), psi + math.pi / 2  # 120 m behind, heading north
        state = PlaneState(float(p[0]), float(p[1]), 100.0, 10 * math.pi, psi)
        planes.append(SimVehicle(i + 1, initial=state))

    def measure() -> tuple[np.ndarray, np.ndarray]:
        st = [v.state for v in planes]
        pos = np.array([[s.north_m, s.east_m] for s in st])
        vel = np.array([[s.speed_mps * math.cos(s.psi_v_rad), -s.speed_mps * math.sin(s.psi_v_rad)]
                        for s in st])
        return pos, vel

    pos, vel = measure()
    ctl.start(pos, vel, np.array([RADIUS, 0.0]))
    steps = round(seconds / DT)
    err = np.empty(steps)
    for k in range(steps):
        pos, _ = measure()
        out = ctl.step(pos, np.ones(5, bool))
        err[k] = math.hypot(*out.error[4])
        for i, v in enumerate(planes):
            (pn, pe), (vn, ve), (an, ae) = (map(float, a[i]) for a in (out.sp_pos, out.sp_vel, out.sp_acc))
            v.on_setpoint(Setpoint((pn, pe, -100.0), (vn, ve, 0.0), (an, ae, 0.0)), k * DT)
        for j in (1, 2):
            for v in planes:
                v.step(k * DT + j * 0.01, 0.01)
    return err


def test_a_far_rejoining_follower_settles_with_the_bound_and_cycles_without() -> None:
    err = _fly((10.0, 10.0))  # the default bound
    settled = next(k for k in range(err.size) if err[k:].max() < 5.0) * DT
    print(f"with the bound: settled within 5 m at {settled:.1f} s")
    assert settled < 45.0 and err[-500:].max() < 1.0
    free = _fly(None)
    print(f"without: max |error| over the last 10 s {free[-500:].max():.1f} m")
    assert free[-500:].max() > 20.0  # the wound-up reference: why the bound exists


def test_the_bound_rejects_nonpositive_values() -> None:
    plant = model.paper_plant()
    design, obs = default_design()
    ref = leader_reference(plant, OMEGA)
    with pytest.raises(ValueError, match="max_reference_gap"):
        FormationController(plant, K=design.K, L=obs.L, X=ref.X, U=ref.U, A1=model.exosystem(OMEGA),
                            h=np.zeros((1, 4)), H=full(1).H(), dt_s=DT, max_reference_gap=(0.0, 1.0))
