"""Skipped ticks: the controller's clock catches up instead of falling behind the aircraft.

When the service stalls for longer than its lag limit it skips ticks (``DeadlineScheduler``); the next
tick's time jumps by several periods. :meth:`FormationLoop.tick` then coasts the controller over the
missed ticks, so the leader's reference (the exosystem) stays where the wall clock says; without it the
reference falls 0.6 m behind the aircraft per skipped 50 Hz tick, for good. Pure: fake vehicle views.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from gcs.control import model
from gcs.control import topology as topo
from gcs.links.liveness import Liveness
from gcs.links.vehicle_view import PositionSample, VehicleView
from gcs.service.formation_loop import FormationLoop

OMEGA, R, DT = math.pi / 20, 200.0, 0.02


def _views(t: float) -> dict[int, VehicleView]:
    """Five vehicles exactly in formation on the circle (centre (-200, 0)) at time t."""
    views = {}
    ang = OMEGA * t
    for i in range(5):
        n = R * math.cos(ang) - R + 10.0 * i
        e = R * math.sin(ang) + 10.0 * i
        vn, ve = -R * OMEGA * math.sin(ang), R * OMEGA * math.cos(ang)
        v = VehicleView(i + 1, Liveness(0.25, 0.0))
        v.liveness.on_message(t)
        v.mode = 15
        v.sample = PositionSample((n, e, -100.0), (vn, ve, 0.0), int(t * 1000), t, t)
        views[i + 1] = v
    return views


def _run(skip_at: int, skipped: int, ticks: int) -> tuple[FormationLoop, float]:
    loop = FormationLoop([1, 2, 3, 4, 5], offsets_ne_m=[(10.0 * i, 10.0 * i) for i in range(1, 5)],
                         topology=topo.preset("full", 4), omega_rad_s=OMEGA, radius_m=R, rate_hz=1 / DT)
    loop.start(_views(0.0), 0.0)
    k = 0
    for j in range(ticks):
        if j == skip_at:
            k += skipped  # the service skipped these ticks: the next one is later
        t = k * DT
        loop.tick(t, t, _views(t))
        k += 1
    return loop, (k - 1) * DT


def test_skipped_ticks_keep_the_leader_reference_on_the_wall_clock() -> None:
    loop, t_last = _run(skip_at=50, skipped=20, ticks=100)
    assert loop.coasted == 20
    v_expected = scipy.linalg.expm(model.exosystem(OMEGA) * (t_last + DT)) @ np.array([R, 0.0])
    np.testing.assert_allclose(loop.ctl.v, v_expected, atol=1e-6)
    assert loop.last is not None
    lead_err = float(np.hypot(*loop.last.error[0]))
    print(f"leader error after 20 skipped ticks: {lead_err:.4f} m")
    assert lead_err < 0.05  # the reference is where the (exactly flying) leader is


def test_without_skips_nothing_coasts() -> None:
    loop, _ = _run(skip_at=-1, skipped=0, ticks=60)
    assert loop.coasted == 0
    assert loop.last is not None and float(np.max(np.abs(loop.last.error))) < 0.05
