"""The last check before a setpoint leaves the ground station (pure): what a fixed-wing can fly.

Whatever the law computed (from telemetry that slipped past the gate, a bug, a numeric blow-up), a
follower is never sent a position farther than ``reach_m`` from the formation's centre, a velocity
above ``speed_max_mps`` or an acceleration above ``accel_max_mps2``: such a setpoint is clamped onto
the envelope (counted). A non-finite one cannot be clamped and is dropped (counted); the vehicle keeps
its last target. Every value out of :meth:`SetpointEnvelope.bound` also fits the MAVLink float32 field
(the ``OverflowError`` of packing x = 3e38 moved by a velocity is impossible).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["BoundedSetpoint", "SetpointEnvelope"]

Vec3 = tuple[float, float, float]

_MAX_ABS_DOWN_M = 1.0e4


@dataclass(frozen=True)
class BoundedSetpoint:
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    acc_ned_mps2: Vec3
    yaw_rad: float
    clamped: bool


@dataclass(frozen=True)
class SetpointEnvelope:
    """``centre_ne_m``: the formation's circle centre; ``reach_m``: the largest distance of a slot
    from it (radius + the largest offset) plus a margin, m."""

    centre_ne_m: tuple[float, float]
    reach_m: float
    speed_max_mps: float
    accel_max_mps2: float

    @classmethod
    def for_formation(cls, centre_ne_m: tuple[float, float], radius_m: float,
                      offsets_ne_m: list[tuple[float, float]], *, margin_m: float, speed_max_mps: float,
                      accel_max_mps2: float) -> SetpointEnvelope:
        far = max((math.hypot(dn, de) for dn, de in offsets_ne_m), default=0.0)
        return cls((float(centre_ne_m[0]), float(centre_ne_m[1])), radius_m + far + margin_m,
                   speed_max_mps, accel_max_mps2)

    def bound(self, pos: Vec3, vel: Vec3, acc: Vec3, yaw_rad: float) -> BoundedSetpoint | None:
        """The setpoint inside the envelope, or None when it is not finite (drop it)."""
        if not all(math.isfinite(x) for x in (*pos, *vel, *acc, yaw_rad)):
            return None
        clamped = False
        cn, ce = self.centre_ne_m
        dn, de = pos[0] - cn, pos[1] - ce
        r = math.hypot(dn, de)
        down = pos[2]
        if r > self.reach_m:
            k = self.reach_m / r
            dn, de, clamped = dn * k, de * k, True
        if abs(down) > _MAX_ABS_DOWN_M:
            down, clamped = math.copysign(_MAX_ABS_DOWN_M, down), True
        v3, cv = _clip_norm(vel, self.speed_max_mps)
        a3, ca = _clip_norm(acc, self.accel_max_mps2)
        return BoundedSetpoint((cn + dn, ce + de, down), v3, a3, math.remainder(yaw_rad, math.tau),
                               clamped or cv or ca)


def _clip_norm(v: Vec3, limit: float) -> tuple[Vec3, bool]:
    n = math.hypot(v[0], v[1], v[2])  # no overflow at 3e38
    if n <= limit:
        return v, False
    k = limit / n
    return (v[0] * k, v[1] * k, v[2] * k), True
