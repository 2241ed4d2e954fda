"""The followers' reference models are kept near the aircraft (anti-windup of the setpoint map).

The law asks far more than the aircraft can give after a large disturbance (here: a follower 10 m off its
slot and 25 deg off the formation's heading: the first thrust command is about -3000 N against the
vehicle's 0..45 N). Integrated open loop, the reference model it sends as the setpoint runs ~180 m away
from the aircraft; bounded to 10 m / 10 m/s from the estimate the follower is back within 1 m in 20 s.
Pure: the controller and vehicle_sim's vehicle model (no network).
"""

from __future__ import annotations

import math

import numpy as np

from tests.test_formation_controller import _controller, _scenario


def _fly(gap: tuple[float, float] | None, heading_offset_deg: float = 25.0) -> tuple[float, float, float]:
    """Worst reference-aircraft position gap (m), follower 2's error at 20 s and at 30 s (m)."""
    from gcs.scenario import runs
    from gcs.scenario.config import shipped_scenario
    from vehicle_sim.model.dynamics import PlaneState
    from vehicle_sim.model.vehicle import Setpoint, SimVehicle

    dt = 0.02
    cfg = shipped_scenario("live_transient")
    cfg = cfg.model_copy(update={"table2": []})  # no topology switch: the full graph throughout
    ctl = _controller(cfg, dt)
    ctl.max_gap = gap
    h = runs.formation_vectors(cfg)
    planes = []
    for i in range(h.shape[0] + 1):
        p = np.array([200.0, 0.0]) + (h[i - 1, :2] if i else 0.0)
        psi = -math.pi / 2
        if i == 2:
            p = p + np.array([10.0, 0.0])
            psi += math.radians(heading_offset_deg)
        state = PlaneState(float(p[0]), float(p[1]), 100.0, 10 * math.pi, psi)
        planes.append(SimVehicle(i + 1, initial=state))

    def measure() -> tuple[np.ndarray, np.ndarray]:
        pos = np.array([[v.state.north_m, v.state.east_m] for v in planes])
        vel = np.array([[v.state.speed_mps * math.cos(v.state.psi_v_rad),
                         -v.state.speed_mps * math.sin(v.state.psi_v_rad)] for v in planes])
        return pos, vel

    pos, vel = measure()
    ctl.start(pos, vel, np.array([200.0, 0.0]))
    worst_gap, e20, e30 = 0.0, math.nan, math.nan
    for k in range(round(30.0 / dt) + 1):
        pos, _ = measure()
        out = ctl.step(pos, np.ones(len(planes), bool))
        worst_gap = max(worst_gap, float(np.linalg.norm(out.sp_pos[2] - pos[2])))
        if k == round(20.0 / dt):
            e20 = float(np.linalg.norm(out.error[2]))
        if k == round(30.0 / dt):
            e30 = float(np.linalg.norm(out.error[2]))
        for i, v in enumerate(planes):
            (pn, pe), (vn, ve), (an, ae) = (map(float, a[i]) for a in (out.sp_pos, out.sp_vel, out.sp_acc))
            v.on_setpoint(Setpoint((pn, pe, -100.0), (vn, ve, 0.0), (an, ae, 0.0)), k * dt)
        for j in (1, 2):
            for v in planes:
                v.step(k * dt + j * 0.01, 0.01)
    return worst_gap, e20, e30


def test_bounded_reference_model_brings_a_misaligned_follower_back() -> None:
    gap, e20, e30 = _fly((10.0, 10.0))
    print(f"bounded: setpoint-aircraft gap at most {gap:.1f} m, error at 20 s {e20:.2f} m, "
          f"at 30 s {e30:.3f} m")
    assert gap < 15.0  # the bound (10 m) plus one tick of motion and the lag of the vehicle's loop
    assert e20 < 1.0 and e30 < 0.1


def test_the_default_controller_bounds_the_reference_model() -> None:
    assert _controller(_scenario(0.02), 0.02).max_gap == (10.0, 10.0)
