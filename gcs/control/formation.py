"""The live FRFTC formation controller: one control tick of the paper's loop, for real vehicles (pure).

Per tick (period ``dt_s``), with the vehicles' measured positions in the model frame (origin at the
leader circle's centre, x = north, z = east):

1. the leader's reference: exosystem (9) ``v' = A1 v`` and ``x_0* = X v`` (regulator equations); the
   leader's setpoint is that reference itself (position, velocity and the acceleration of ``U v``);
2. the consensus law (17)/(20) ``u = (H (x) K) Phi + q1 + U vhat`` over the current graph, with
   ``Phi_i = xhat_i - xhat_0 - h_i`` (``xhat_0`` the leader's estimate, or the reference ``X v`` when the
   leader is lost: the "virtual leader");
3. each follower's setpoint: the trajectory model (38) predicts under its ``u_i`` (see
   :mod:`gcs.control.setpoint` and "The live loop" in the README): in ``reference`` mode (default) a
   reference model ``x_r' = A x_r + B u`` per follower is integrated over the tick (exact zero-order
   hold) and its position, velocity and acceleration are sent; in ``estimate`` mode the setpoint is the
   follower's own estimate ``xhat_i`` with the acceleration of ``u_i``. With ``accel_limits`` the
   acceleration sent is clipped to the vehicle's envelope (along/across its setpoint velocity); the
   reference models and observers keep the law's ``u``: the law is linear and its certificate local,
   the clamp is what keeps a 50 m push from commanding hundreds of m/s^2;
4. the Luenberger observers (13) per vehicle on the measured position, fed the commanded input (the
   GCS does not see the vehicle's actuators in model (38)'s terms: a fault at the vehicle shows up in
   the innovation);
5. the distributed observer of the exosystem state over the current graph.

The same functions as the offline simulator: :class:`gcs.control.law.ConsensusLaw`,
:class:`gcs.control.observers.DiscreteObserver`, :class:`gcs.control.observers.DiscreteDistributedObserver`.
The graph and the gain can be swapped between ticks (:meth:`FormationController.set_graph`,
:meth:`FormationController.set_gain`); a follower can be removed and re-initialised from its measured
state (:meth:`FormationController.reset_vehicle`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from gcs.control.checks import DimensionError, check_matrix
from gcs.control.law import ConsensusLaw, formation_compensation
from gcs.control.observers import DiscreteDistributedObserver, DiscreteObserver, zoh
from gcs.control.setpoint import AccelLimits, OutputMap

F64 = NDArray[np.float64]
SetpointMode = Literal["reference", "estimate"]

__all__ = ["FormationController", "TickOutput", "circle_through"]


def circle_through(pos_ne: ArrayLike, vel_ne: ArrayLike, radius_m: float) -> tuple[F64, F64]:
    """Centre (NED north, east; m) of the leader circle on which a vehicle at ``pos_ne`` flying along
    ``vel_ne`` already is, for the exosystem's turning sense (omega > 0 turns +x into +z: clockwise seen
    from above), and the exosystem's initial state ``v(0) = pos - centre``.

    On ``v' = A1 v`` the velocity at ``r`` is ``omega (-r_z, r_x)``, so ``r = R (d_z, -d_x)`` for the
    unit direction ``d`` of the velocity.
    """
    p = np.asarray(pos_ne, dtype=float)
    d = np.asarray(vel_ne, dtype=float)
    speed = float(np.hypot(d[0], d[1]))
    if not (speed > 1e-6 and np.all(np.isfinite(p))):
        raise ValueError(f"circle_through needs a finite position and a moving vehicle, got {p}, {d}")
    if not radius_m > 0:
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    d = d / speed
    r = float(radius_m) * np.array([d[1], -d[0]])
    return p - r, r


@dataclass(frozen=True, eq=False)
class TickOutput:
    """One tick's result, leader first (index 0), followers 1..N; model frame."""

    u: F64  # (V, 2) model input: the leader's reference input U v, the followers' law output
    sp_pos: F64  # (V, 2) setpoint position, m
    sp_vel: F64  # (V, 2) setpoint velocity, m/s
    sp_acc: F64  # (V, 2) setpoint acceleration (feedforward), m/s^2
    error: F64  # (V, 2) formation error from the measured positions, m
    slot: F64  # (V, 2) where the formation wants each vehicle (leader: the reference), m
    #: (V,) True where the acceleration was clipped to the vehicle's limits (None: no limits set)
    clipped: NDArray[np.bool_] | None = None


class FormationController:
    """Observers, law and setpoint map of the live loop (mutable state, pure numpy; see module doc).

    ``h`` (N, n) formation vectors, ``H`` (N, N) = L + Delta of the current graph (an isolated follower has
    a zero row and column), ``K`` (m, n), ``L`` (n, p) observer gain, ``X``/``U`` the leader's regulator
    solution, ``A1`` the exosystem matrix.
    """

    def __init__(
        self,
        plant: Any,
        *,
        K: ArrayLike,
        L: ArrayLike,
        X: ArrayLike,
        U: ArrayLike,
        A1: ArrayLike,
        h: ArrayLike,
        H: ArrayLike,
        dt_s: float,
        do_gain: float = 2.0,
        setpoint_mode: SetpointMode = "reference",
        max_reference_gap: tuple[float, float] | None = (10.0, 10.0),
        accel_limits: AccelLimits | None = None,
    ) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        if setpoint_mode not in ("reference", "estimate"):
            raise ValueError(f"setpoint_mode must be 'reference' or 'estimate', got {setpoint_mode!r}")
        self.plant = plant
        a = np.asarray(plant.A, dtype=float)
        b = np.asarray(plant.B, dtype=float)
        n, m = b.shape
        self.n, self.m = n, m
        self.h = check_matrix("h", h, (np.asarray(h).shape[0], n))
        self.N = int(self.h.shape[0])
        self.dt = float(dt_s)
        self.X = check_matrix("X", X, (n, 2))
        self.U = check_matrix("U", U, (m, 2))
        self.A1 = check_matrix("A1", A1, (2, 2))
        self.do_gain = float(do_gain)
        self.setpoint_mode: SetpointMode = setpoint_mode
        if max_reference_gap is not None and not all(g > 0 for g in max_reference_gap):
            raise ValueError(f"max_reference_gap must be positive (m, m/s), got {max_reference_gap}")
        #: (position m, velocity m/s) bound of |reference model - estimate| per follower (None: unbounded)
        self.max_gap: tuple[float, float] | None = (
            None if max_reference_gap is None else (float(max_reference_gap[0]), float(max_reference_gap[1])))
        self.out = OutputMap.from_plant(plant)
        #: the vehicles' acceleration envelope (None: the law's u unclipped, as the offline simulator)
        self.accel_limits = accel_limits
        self.observer = DiscreteObserver.from_plant(plant, L, dt_s)
        self.observer_gain = check_matrix("L", L, (n, np.asarray(plant.C).shape[0]))
        self.Ad, self.Bd = zoh(a, b, dt_s)
        self.EA = np.asarray(scipy.linalg.expm(self.A1 * dt_s))
        # feedforward at mid-step (as the offline simulator): removes the hold's half-step lag
        self._ff_half = np.asarray(scipy.linalg.expm(self.A1 * dt_s / 2.0))
        self.law = ConsensusLaw.build(plant, K, self.U)
        self.q1 = formation_compensation(a, self.law.Bhat, self.h)
        self.H = self._check_graph(H)
        self.dobs = DiscreteDistributedObserver.build(self.A1, self.H, self.do_gain, dt_s)
        V = self.N + 1
        self.v = np.zeros(2)
        self.vhat = np.zeros((self.N, 2))
        self.xhat = np.zeros((V, n))
        self.xref = np.zeros((V, n))
        self.virtual_leader = False
        self.k = 0
        self._last_u: F64 | None = None
        # hand-back from the virtual leader to the returned leader: an offset (n,) added to the
        # leader's estimate in the law, ramped from 1 to 0 over _handoff_n ticks (no step)
        self._handoff: F64 | None = None
        self._handoff_n = 0
        self._handoff_k = 0

    # ------------------------------------------------------------------------------ set-up
    def _check_graph(self, H: ArrayLike) -> F64:
        hm = check_matrix("H", H, (self.N, self.N))
        if not np.allclose(hm, hm.T, atol=1e-12):
            raise DimensionError("H must be symmetric (undirected follower graph)")
        return hm

    def start(self, pos: ArrayLike, vel: ArrayLike, v0: ArrayLike) -> None:
        """Initialise from the measured positions/velocities (V, 2) and the exosystem state ``v0`` (2,):
        observers and reference models start at the measured states, the distributed observers exact."""
        x = self.out.state(np.asarray(pos, dtype=float), np.asarray(vel, dtype=float))
        if x.shape != (self.N + 1, self.n):
            raise DimensionError(f"pos/vel: expected {self.N + 1} vehicles, got shape {x.shape}")
        self.v = np.array(v0, dtype=float).reshape(2)
        self.vhat = np.tile(self.v, (self.N, 1))
        self.xhat = x.copy()
        self.xref = x.copy()
        self.k = 0

    def set_graph(self, H: ArrayLike) -> None:
        """Swap the graph between ticks (a topology decision)."""
        hm = self._check_graph(H)
        self.H = hm
        self.dobs = DiscreteDistributedObserver.build(self.A1, hm, self.do_gain, self.dt)

    def set_gain(self, K: ArrayLike) -> None:
        """Swap the feedback gain between ticks (a new certified design)."""
        self.law = ConsensusLaw.build(self.plant, K, self.U)

    def reset_vehicle(self, i: int, pos: ArrayLike, vel: ArrayLike) -> None:
        """Re-initialise vehicle ``i`` (0 = leader) from its measured state (a rejoin)."""
        x = self.out.state(np.asarray(pos, dtype=float), np.asarray(vel, dtype=float))
        self.xhat[i] = x
        self.xref[i] = x
        if i > 0:
            self.vhat[i - 1] = self.v

    def resync_phase(self, leader_pos: ArrayLike, handback_ticks: int) -> float:
        """Move the exosystem's phase to the leader's measured position ``leader_pos`` (2,) (model
        frame: around the circle centre), keeping the circle's radius; the distributed observers
        follow exactly. With the virtual leader on (the leader is returning) the followers are handed
        back to the leader's estimate over ``handback_ticks`` ticks: the law adds the offset between
        the reference they were flying and the leader's estimate, ramped to zero. Returns the phase
        change, rad."""
        p = np.asarray(leader_pos, dtype=float).reshape(2)
        r = float(np.hypot(*self.v))
        d = float(np.hypot(*p))
        if not (d > 1e-6 and np.isfinite(d)):
            return 0.0
        old_v = self.v.copy()
        old_xh0 = self.X @ old_v if self.virtual_leader else self.xhat[0].copy()
        self.v = p * (r / d)
        self.vhat = np.tile(self.v, (self.N, 1))
        self.xref[0] = self.X @ self.v
        if self.virtual_leader and handback_ticks > 0:
            self._handoff = np.asarray(old_xh0 - self.xhat[0], dtype=float)
            self._handoff_n = self._handoff_k = int(handback_ticks)
        return float(np.arctan2(old_v[0] * self.v[1] - old_v[1] * self.v[0], old_v @ self.v))

    @property
    def handing_back(self) -> bool:
        """True while the followers' hand-back ramp to the returned leader runs."""
        return self._handoff is not None

    def reference_state(self) -> F64:
        """The leader's reference state ``X v`` (n,)."""
        return np.asarray(self.X @ self.v)

    # -------------------------------------------------------------------------------- tick
    def step(self, pos: ArrayLike, valid: ArrayLike) -> TickOutput:
        """One tick: measured positions (V, 2) at this tick's time (m, model frame), ``valid`` (V,) True
        where the sample is fresh (a lost vehicle's observer predicts without correction)."""
        y = np.asarray(pos, dtype=float)
        ok = np.asarray(valid, dtype=bool)
        out = self.out
        v = self.v
        x_ref0 = self.X @ v
        ff = self.U @ (self._ff_half @ v)
        # followers: the consensus law over the current graph
        xh0 = x_ref0 if self.virtual_leader else self.xhat[0]
        ho = self._handoff
        if ho is not None and not self.virtual_leader:
            xh0 = xh0 + ho * (self._handoff_k / self._handoff_n)
            self._handoff_k -= 1
            if self._handoff_k <= 0:
                self._handoff = None
        vh_ff = self.vhat @ self._ff_half.T
        u_f = self.law(self.H, self.xhat[1:], xh0, self.h, vh_ff, q1=self.q1)
        u = np.vstack([ff[None, :], u_f])
        base = self.xref if self.setpoint_mode == "reference" else self.xhat
        base = base.copy()
        base[0] = x_ref0
        sp_pos = out.position(base)
        sp_vel = out.velocity(base)
        sp_acc = out.acceleration(base, u)
        clipped = None
        if self.accel_limits is not None:
            # the clamp: the feedforward sent is what the aircraft can fly. The reference models and the
            # observers keep the law's u (the reference is held near the estimate by max_reference_gap).
            # Integrating the clipped input in the reference models instead dragged a pushed follower's
            # neighbours less with a stand-in tracker (1.3 m against 5 m), but with the fleet's vehicle
            # model a follower rejoining from far behind then took more than 30 s to settle (make demo
            # isolated it), so the clamp stays on the feedforward alone
            sp_acc, clipped = self.accel_limits.clamp(sp_acc, sp_vel)
        slot = np.empty_like(sp_pos)
        slot[0] = out.position(x_ref0)
        if self.virtual_leader or ho is not None:
            # the leader is lost (or being handed back): the followers fly the reference, and their
            # error is from the slots they are asked to hold, not from a stale leader sample
            slot[1:] = out.position(xh0) + out.position(self.h)
        else:
            slot[1:] = y[0] + out.position(self.h)
        error = y - slot
        # advance: reference models, observers, exosystem and distributed observer
        self.xref = self.xref @ self.Ad.T + u @ self.Bd.T
        self.xref[0] = self.X @ (self.EA @ v)
        self.xhat = self._observe(self.xhat, u, y, ok)
        if self.max_gap is not None:
            self._bound_reference_gap(*self.max_gap)
        self.vhat, self.v = self.dobs.step(self.vhat, v)
        self.k += 1
        self._last_u = u
        return TickOutput(u, sp_pos, sp_vel, sp_acc, error, slot, clipped)

    def coast(self, steps: int) -> None:
        """Advance ``steps`` ticks without a measurement or a new law evaluation (ticks the service
        skipped: a process stalled for longer than its lag limit). The exosystem, the distributed
        observers, the reference models and the Luenberger predictions move on with the last input held,
        so the leader's reference stays on the wall clock instead of falling ``steps * dt`` behind the
        aircraft (at 31 m/s, 0.6 m per skipped 50 Hz tick, kept for good)."""
        u = self._last_u
        for _ in range(int(steps)):
            v = self.v
            if u is not None:
                self.xref = self.xref @ self.Ad.T + u @ self.Bd.T
                self.xhat = self.xhat @ self.Ad.T + u @ self.Bd.T
            self.vhat, self.v = self.dobs.step(self.vhat, v)
            self.xref[0] = self.X @ self.v
            self.k += 1
        if self.max_gap is not None:
            self._bound_reference_gap(*self.max_gap)

    def _bound_reference_gap(self, gp: float, gv: float) -> None:
        """Anti-windup of the followers' reference models: keep each within ``max_gap`` (position m,
        velocity m/s) of the follower's estimate, moving it back along the gap.

        The law's input is unbounded (the FRFTC gain asks hundreds of N of thrust for a 10 m error), the
        vehicle is not (0..45 N, |beta| <= 1): integrated open loop under such a ``u`` the reference
        model runs away from the aircraft (measured: 180 m after 6 s from a 10 m, 25 deg start), and the
        vehicle's tracking loop chases a point it cannot reach. In normal flight the gap stays well
        under the bound (0.6 m on the circle) and nothing changes (exact-tracker equivalence holds)."""
        d = self.xref[1:] - self.xhat[1:]
        out = self.out
        pn = np.sqrt(np.sum(np.square(out.position(d)), axis=1))
        vn = np.sqrt(np.sum(np.square(out.velocity(d)), axis=1))
        scale = np.minimum(1.0, np.minimum(gp / np.maximum(pn, 1e-12), gv / np.maximum(vn, 1e-12)))
        if np.any(scale < 1.0):
            self.xref[1:] = self.xhat[1:] + d * scale[:, None]

    def _observe(self, xhat: F64, u: F64, y: F64, ok: F64) -> F64:
        corrected = self.observer.step(xhat, u, y)
        predicted = xhat @ self.Ad.T + u @ self.Bd.T
        return np.where(ok[:, None], corrected, predicted)
