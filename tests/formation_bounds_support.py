"""A closed loop of the live service's FormationLoop over VehicleViews fed crafted samples (no sockets).

The vehicles are stand-ins for "aircraft + GUIDED loop": a point mass tracking the setpoint it was sent
with a PD law on position and velocity plus the setpoint's acceleration as feedforward, its acceleration
limited to the same envelope (:class:`gcs.control.setpoint.AccelLimits`): an aircraft cannot pull more
than its envelope whatever it is told. Used by tests/test_formation_bounds.py and tests/bench_formation.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.control import topology as topo
from gcs.control.setpoint import AccelLimits
from gcs.links.liveness import Liveness
from gcs.links.vehicle_view import PositionSample, VehicleView
from gcs.service.formation_loop import FormationLoop, Setpoint

OMEGA, RADIUS, DT = math.pi / 20, 200.0, 0.02
SYSIDS = [1, 2, 3, 4, 5]
OFFSETS = [(10.0 * i, 10.0 * i) for i in range(1, 5)]
#: the stand-in tracker's gains: 0.5 rad/s, critically damped (1/s^2, 1/s)
KP, KD = 0.25, 1.0
SHIPPED = AccelLimits()


@dataclass
class Tracker:
    pos: np.ndarray
    vel: np.ndarray
    limits: AccelLimits = field(default_factory=AccelLimits)

    def step(self, sp: Setpoint | None, dt: float, offset: np.ndarray) -> None:
        """One ``dt`` tracking ``sp`` displaced by ``offset`` (a tracking error put there on purpose)."""
        if sp is None:
            a = np.zeros(2)
        else:
            a = (np.array(sp.acc_ned_mps2[:2]) + KP * (np.array(sp.pos_ned_m[:2]) + offset - self.pos)
                 + KD * (np.array(sp.vel_ned_mps[:2]) - self.vel))
        a = self.limits.clamp(a[None, :], self.vel[None, :])[0][0]
        self.vel = self.vel + a * dt
        self.pos = self.pos + self.vel * dt


@dataclass
class Run:
    """Per tick: setpoints by sysid, and the formation errors (V, 2) the loop measured."""

    setpoints: list[dict[int, Setpoint]]
    errors: np.ndarray  # (ticks, V, 2), m


def fly(seconds: float, *, push_at_s: float | None = None, push_sysid: int = 3,
        push_ne_m: tuple[float, float] = (0.0, 50.0), accel_limits: AccelLimits | None = SHIPPED,
        offset_of: dict[int, Callable[[float], Any]] | None = None) -> Run:
    """Five vehicles start in formation on the leader circle and fly ``seconds``; at ``push_at_s`` the
    vehicle ``push_sysid`` is moved by ``push_ne_m`` (m). ``offset_of[sysid]``: a callable t -> (2,) array,
    the tracking error that vehicle flies with (it tracks its setpoint displaced by it)."""
    loop = FormationLoop(SYSIDS, offsets_ne_m=OFFSETS, topology=topo.preset("full", 4), omega_rad_s=OMEGA,
                         radius_m=RADIUS, rate_hz=1.0 / DT, accel_limits=accel_limits)
    v0 = RADIUS * OMEGA
    planes = {s: Tracker(np.array([RADIUS + (OFFSETS[i - 1][0] if i else 0.0),
                                   OFFSETS[i - 1][1] if i else 0.0]), np.array([0.0, v0]))
              for i, s in enumerate(SYSIDS)}
    views = {s: VehicleView(s, Liveness(0.25, 0.0)) for s in SYSIDS}
    for v in views.values():
        v.mode = 15  # GUIDED

    def feed(t: float) -> None:
        for s, v in views.items():
            p, vel = planes[s].pos, planes[s].vel
            v.sample = PositionSample((float(p[0]), float(p[1]), -100.0), (float(vel[0]), float(vel[1]), 0.0),
                                      int(t * 1000), t, t)
            v.liveness.on_message(t)

    feed(0.0)
    loop.start(views, 0.0)
    steps = round(seconds / DT)
    push_k = None if push_at_s is None else round(push_at_s / DT)
    sps: list[dict[int, Setpoint]] = []
    errs = np.empty((steps, len(SYSIDS), 2))
    zero = np.zeros(2)
    for k in range(steps):
        t = k * DT
        if k == push_k:
            planes[push_sysid].pos = planes[push_sysid].pos + np.asarray(push_ne_m, dtype=float)
        feed(t)
        setpoints, snap = loop.tick(t, t, views)
        by = {sp.sysid: sp for sp in setpoints}
        sps.append(by)
        assert snap.error_ne_m is not None
        errs[k] = snap.error_ne_m
        for s in SYSIDS:
            off = zero if offset_of is None or s not in offset_of else np.asarray(offset_of[s](t))
            planes[s].step(by.get(s), DT, off)
    return Run(sps, errs)


def along_across(sp: Setpoint) -> tuple[float, float]:
    """A setpoint's acceleration along and across its own velocity, m/s^2."""
    vn, ve = sp.vel_ned_mps[:2]
    an, ae = sp.acc_ned_mps2[:2]
    speed = math.hypot(vn, ve)
    tn, te = vn / speed, ve / speed
    return an * tn + ae * te, -an * te + ae * tn
