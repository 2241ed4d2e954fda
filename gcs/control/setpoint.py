"""From the paper's model state and input to a GUIDED setpoint, and back (pure numpy).

The ground station is an outer loop around "vehicle + autopilot": the vehicle's GUIDED mode tracks a
position + velocity + acceleration setpoint with its own inner loop, so what the law's input
``u = [P, beta]`` must become is the trajectory model (38) predicts under ``u``.

For a plant whose output has relative degree two (``C B = 0``, ``C A B`` invertible), as (38)::

    y    = C x                     position (x, z) = (north, east), m
    y'   = C A x                   velocity, m/s
    y''  = C A^2 x + C A B u       acceleration, m/s^2

so a state maps to a (position, velocity) pair and an input to an acceleration, and both maps invert:
``x = [C; C A]^-1 [y; y']`` and ``u = (C A B)^-1 (y'' - C A^2 x)``. For (38) this is the
double-integrator reading of the model: ``x = [n, e, v_n, v_e / 3.1416]``, ``a_n = 0.1 P`` and
``a_e = 3.1416 (beta + 0.0101 v_n)``. The inverse input map turns a measured acceleration into the
"equivalent applied input": the ``u`` that would have produced the vehicle's motion in model (38).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.control.checks import DimensionError

F64 = NDArray[np.float64]

__all__ = ["AccelLimits", "OutputMap"]

_RELDEG_TOL = 1e-12


def _ro(a: Any) -> F64:
    out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class OutputMap:
    """The relative-degree-2 output map of a plant (see the module docstring); arrays are read-only.

    Shapes broadcast over leading axes: states ``[..., n]``, inputs ``[..., m]``, outputs ``[..., p]``.
    """

    C: F64  # (p, n)
    CA: F64  # (p, n)
    CA2: F64  # (p, n)
    CAB: F64  # (p, m)
    O2_inv: F64  # (n, 2p): [C; C A]^-1
    CAB_inv: F64  # (m, p)

    @staticmethod
    def from_plant(plant: Any) -> OutputMap:
        a = np.asarray(plant.A, dtype=float)
        b = np.asarray(plant.B, dtype=float)
        c = np.asarray(plant.C, dtype=float)
        n, m, p = a.shape[0], b.shape[1], c.shape[0]
        if 2 * p != n or m != p:
            raise DimensionError(
                f"plant: the setpoint map needs n = 2p states and m = p inputs (position, velocity and "
                f"acceleration of p axes), got n = {n}, m = {m}, p = {p}"
            )
        cb = c @ b
        if np.max(np.abs(cb)) > _RELDEG_TOL:
            raise DimensionError(
                f"plant: C B must be 0 (the input must not move the position directly), got {cb.tolist()}"
            )
        ca = c @ a
        cab = ca @ b
        if np.linalg.matrix_rank(cab) < m:
            raise DimensionError(f"plant: C A B must be invertible (each input drives an acceleration), got "
                                 f"{cab.tolist()}")
        o2 = np.vstack([c, ca])
        if np.linalg.matrix_rank(o2) < n:
            raise DimensionError("plant: [C; C A] must be invertible (position and velocity fix the state)")
        return OutputMap(_ro(c), _ro(ca), _ro(ca @ a), _ro(cab), _ro(np.linalg.inv(o2)),
                         _ro(np.linalg.inv(cab)))

    def position(self, x: ArrayLike) -> F64:
        """``C x``: position, m."""
        return np.asarray(np.asarray(x, dtype=float) @ self.C.T)

    def velocity(self, x: ArrayLike) -> F64:
        """``C A x``: velocity, m/s."""
        return np.asarray(np.asarray(x, dtype=float) @ self.CA.T)

    def acceleration(self, x: ArrayLike, u: ArrayLike) -> F64:
        """``C A^2 x + C A B u``: the acceleration the model predicts under ``u``, m/s^2."""
        return np.asarray(np.asarray(x, dtype=float) @ self.CA2.T + np.asarray(u, dtype=float) @ self.CAB.T)

    def state(self, pos: ArrayLike, vel: ArrayLike) -> F64:
        """The model state with this position (m) and velocity (m/s)."""
        yy = np.concatenate([np.asarray(pos, dtype=float), np.asarray(vel, dtype=float)], axis=-1)
        return np.asarray(yy @ self.O2_inv.T)

    def input_for(self, x: ArrayLike, acc: ArrayLike) -> F64:
        """The input that gives acceleration ``acc`` (m/s^2) in state ``x``: the equivalent applied input."""
        rhs = np.asarray(acc, dtype=float) - np.asarray(x, dtype=float) @ self.CA2.T
        return np.asarray(rhs @ self.CAB_inv.T)


@dataclass(frozen=True)
class AccelLimits:
    """What a fixed-wing at cruise can do with its acceleration, split along and across its velocity
    (m/s^2). The defaults are the shipped vehicles' (vehicle_sim.model.dynamics.AirframeParams):

    * ``lateral_mps2 = 9.81``: ``g tan(45 deg)``, a coordinated turn at ArduPlane's default roll limit
      (ROLL_LIMIT_DEG = 45); the simulated airframe gives ``(P0 + Y_beta) beta / m = 10 m/s^2`` at its
      +-1 rad sideslip limit. The 200 m leader circle takes 4.93 of it.
    * ``forward_mps2 = 3.5``: full thrust less cruise drag, ``(45 N - 10 N) / 10 kg``.
    * ``braking_mps2 = 1.0``: idle, cruise drag only, ``10 N / 10 kg``.
    """

    lateral_mps2: float = 9.81
    forward_mps2: float = 3.5
    braking_mps2: float = 1.0

    def __post_init__(self) -> None:
        vals = (self.lateral_mps2, self.forward_mps2, self.braking_mps2)
        if not all(v > 0 and np.isfinite(v) for v in vals):
            raise ValueError(f"acceleration limits must be > 0 and finite (m/s^2), got {vals}")

    def clamp(self, acc: ArrayLike, vel: ArrayLike) -> tuple[F64, NDArray[np.bool_]]:
        """``acc`` (V, 2) clipped to the limits in the frame of ``vel`` (V, 2; along = the velocity's
        direction); a row with no usable velocity (< 0.1 m/s) is clipped to the smallest limit in norm.
        Returns the clipped accelerations and which rows were clipped."""
        a = np.asarray(acc, dtype=float)
        v = np.asarray(vel, dtype=float)
        speed = np.hypot(v[:, 0], v[:, 1])
        moving = speed > 0.1
        t = np.where(moving[:, None], v / np.maximum(speed, 1e-12)[:, None], np.array([1.0, 0.0]))
        along = a[:, 0] * t[:, 0] + a[:, 1] * t[:, 1]
        across = -a[:, 0] * t[:, 1] + a[:, 1] * t[:, 0]
        along_c = np.clip(along, -self.braking_mps2, self.forward_mps2)
        across_c = np.clip(across, -self.lateral_mps2, self.lateral_mps2)
        out = np.stack([along_c * t[:, 0] - across_c * t[:, 1],
                        along_c * t[:, 1] + across_c * t[:, 0]], axis=1)
        # standing still (never on a fixed-wing in flight): no frame, bound the norm
        lim = min(self.lateral_mps2, self.forward_mps2, self.braking_mps2)
        norm = np.hypot(a[:, 0], a[:, 1])
        still = a * np.minimum(1.0, lim / np.maximum(norm, 1e-12))[:, None]
        out = np.where(moving[:, None], out, still)
        clipped = np.any(np.abs(out - a) > 1e-12, axis=1)
        return out, clipped
