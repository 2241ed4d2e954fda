"""One control tick of the live service over the fleet's vehicle views (no sockets, time injected).

:class:`FormationLoop` owns the pure :class:`gcs.control.formation.FormationController`, the current
topology, the model frame (origin at the leader circle's centre, chosen at start so the leader is
already on the circle), the sliding-window ACE and the run record. Each tick it reads the vehicles'
latest position samples (extrapolated to the tick time with their velocity), runs the controller and
returns the setpoints to send plus a :class:`TickSnapshot` -- the seam for the security schema and the
bus (errors, link ages, modes, the graph, the ACE). Topology and gain are swapped between ticks
(:meth:`set_topology`, :meth:`set_gain`), and a vehicle can be taken out of / back into control
(:meth:`set_status`, :meth:`reset_vehicle`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from gcs.control import model
from gcs.control.ace import SlidingAce
from gcs.control.design.design_cache import default_design
from gcs.control.design.regulator import leader_reference
from gcs.control.formation import FormationController, TickOutput, circle_through
from gcs.control.law import check_formation
from gcs.control.setpoint import AccelLimits
from gcs.control.topology import Topology
from gcs.links.liveness import LinkState
from gcs.links.vehicle_view import VehicleView
from gcs.security import Status
from protocol.ardupilot import PlaneMode

F64 = NDArray[np.float64]

__all__ = ["FormationLoop", "Setpoint", "TickSnapshot", "VehicleSnapshot"]

_NAN3 = (math.nan, math.nan, math.nan)
_SHIPPED_LIMITS = AccelLimits()  # the shipped vehicles' envelope (see AccelLimits)


class Setpoint(NamedTuple):
    """A SET_POSITION_TARGET_LOCAL_NED for one vehicle (NED; valid at ``t_mono_s``).

    A NamedTuple (immutable, typed): one is built per vehicle and tick, at a twelfth of a frozen
    dataclass's cost (measured: 0.6 us against 8 us for 13 fields on the 2-core test machine)."""

    sysid: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    acc_ned_mps2: tuple[float, float, float]
    yaw_rad: float
    t_mono_s: float
    #: the longest a late send moves the reference along its own motion, s (beyond: held there)
    max_extrapolation_s: float = 0.1

    def extrapolated(self, t_mono_s: float) -> Setpoint:
        """The same reference, moved along its own motion to ``t_mono_s`` (a late tick's setpoint), by at
        most ``max_extrapolation_s``: the acceleration is the vehicle-bounded feedforward, so the move
        is bounded too (``v dt + a dt^2 / 2``; at 9.81 m/s^2 and 0.1 s, 5 cm from the acceleration)."""
        dt = min(max(t_mono_s - self.t_mono_s, 0.0), self.max_extrapolation_s)
        (pn, pe, pd), (vn, ve, vd), acc = self.pos_ned_m, self.vel_ned_mps, self.acc_ned_mps2
        an, ae, ad = acc
        h = 0.5 * dt * dt
        return Setpoint(self.sysid, (pn + vn * dt + an * h, pe + ve * dt + ae * h, pd + vd * dt + ad * h),
                        (vn + an * dt, ve + ae * dt, vd + ad * dt), acc, self.yaw_rad, t_mono_s,
                        self.max_extrapolation_s)


class VehicleSnapshot(NamedTuple):
    """One vehicle in a :class:`TickSnapshot` (immutable; a NamedTuple for the per-tick cost)."""

    sysid: int
    role: str  # "leader" | "follower"
    status: Status
    link_up: bool
    link_age_s: float
    mode: str
    armed: bool
    failsafe: bool
    flown: bool  # got a setpoint this tick
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    slot_ne_m: tuple[float, float]
    error_m: tuple[float, float]


@dataclass(frozen=True)
class TickSnapshot:
    """What the tick saw and did: the input of the security schema and the bus."""

    t_s: float
    k: int
    vehicles: tuple[VehicleSnapshot, ...]
    topology: Topology
    ace: float
    ace_entries: F64  # (V, 2) sliding-window squared L2 entries (m^2 s), leader first
    virtual_leader: bool
    #: the same figures as ``vehicles`` as (V, 2) arrays, leader first (north, east; m): for consumers
    #: that want arrays (the run record) without a per-vehicle loop. None in a hand-built snapshot.
    error_ne_m: F64 | None = None
    pos_ne_m: F64 | None = None
    slot_ne_m: F64 | None = None

    def by_sysid(self) -> dict[int, VehicleSnapshot]:
        return {v.sysid: v for v in self.vehicles}


class FormationLoop:
    """See the module docstring. ``sysids``: leader first, then followers in follower order."""

    def __init__(
        self,
        sysids: Sequence[int],
        *,
        offsets_ne_m: Sequence[tuple[float, float]],
        topology: Topology,
        omega_rad_s: float,
        radius_m: float,
        rate_hz: float,
        lambda_interval: tuple[float, float] = (0.1, 5.5),
        setpoint_mode: str = "reference",
        do_gain: float = 2.0,
        link_timeout_s: float = 0.25,
        ace_window_s: float = 10.0,
        design: Any | None = None,
        accel_limits: AccelLimits | None = _SHIPPED_LIMITS,
        max_reference_gap: tuple[float, float] | None = (10.0, 10.0),
        max_extrapolation_s: float = 0.1,
    ) -> None:
        self.sysids = [int(s) for s in sysids]
        self.N = len(self.sysids) - 1
        if self.N < 1:
            raise ValueError("a formation needs a leader and at least one follower")
        if len(offsets_ne_m) != self.N:
            raise ValueError(f"{len(offsets_ne_m)} formation offsets for {self.N} followers")
        if topology.n != self.N:
            raise ValueError(f"topology has {topology.n} followers, the fleet {self.N}")
        topology.validate()
        self.dt = 1.0 / float(rate_hz)
        self.radius_m = float(radius_m)
        self.link_timeout_s = float(link_timeout_s)
        if not (max_extrapolation_s >= 0.0 and math.isfinite(max_extrapolation_s)):
            raise ValueError(f"max_extrapolation_s must be >= 0 and finite, got {max_extrapolation_s}")
        self.max_extrapolation_s = float(max_extrapolation_s)
        plant = model.paper_plant()
        if design is None:
            design, obs = default_design(plant, lambda_interval)
        else:
            design, obs = design
        if not design.ok:
            raise RuntimeError(f"FRFTC synthesis failed: status {design.status}")
        self.design = design
        ref = leader_reference(plant, omega_rad_s)
        h = np.array([[dn, de, 0.0, 0.0] for dn, de in offsets_ne_m], dtype=float)
        check_formation(plant, h)
        self.h_ne = h[:, :2].copy()
        self.topology = topology
        self.ctl = FormationController(
            plant, K=design.K, L=obs.L, X=ref.X, U=ref.U, A1=model.exosystem(omega_rad_s), h=h,
            H=topology.H(), dt_s=self.dt, do_gain=do_gain, setpoint_mode=setpoint_mode,  # type: ignore[arg-type]
            max_reference_gap=max_reference_gap, accel_limits=accel_limits,
        )
        V = self.N + 1
        self.status = {s: Status.ACTIVE for s in self.sysids}
        self.ace = SlidingAce(ace_window_s, V, max_samples=int(ace_window_s * rate_hz) + 16)
        self.centre_ne = np.zeros(2)
        self._centre = (0.0, 0.0)
        self.started = False
        self.k = 0
        self._valid = np.ones(V, dtype=bool)
        self.last: TickOutput | None = None
        self.last_t_s: float | None = None
        self.coasted = 0  # ticks the controller advanced without a tick (skipped by the service)

    # ------------------------------------------------------------------------------ set-up
    def start(self, views: Mapping[int, VehicleView], t_mono_s: float) -> None:
        """Start the formation from the measured states: the circle through the leader, observers at
        the measured states."""
        pos = np.empty((self.N + 1, 2))
        vel = np.empty((self.N + 1, 2))
        for i, s in enumerate(self.sysids):
            sample = views[s].sample
            if sample is None:
                raise RuntimeError(f"vehicle {s} has sent no LOCAL_POSITION_NED yet")
            pos[i] = sample.extrapolated_ne(t_mono_s)
            vel[i] = sample.vel_ned_mps[:2]
        centre, v0 = circle_through(pos[0], vel[0], self.radius_m)
        self.centre_ne = centre
        self._centre = (float(centre[0]), float(centre[1]))
        self.ctl.start(pos - centre, vel, v0)
        self.started = True

    def set_topology(self, topology: Topology) -> None:
        """Swap the graph between ticks (an isolated follower gets a zero row in H)."""
        if topology.n != self.N:
            raise ValueError(f"topology has {topology.n} followers, the fleet {self.N}")
        topology.validate()
        self.topology = topology
        self.ctl.set_graph(topology.H())

    def set_gain(self, design: Any) -> None:
        """Install a new certified design (status optimal, checked) between ticks."""
        if not design.ok:
            raise ValueError(f"refusing a design with status {design.status}")
        self.design = design
        self.ctl.set_gain(design.K)

    def set_status(self, sysid: int, status: Status) -> None:
        self.status[sysid] = status

    def reset_vehicle(self, sysid: int, views: Mapping[int, VehicleView], t_mono_s: float) -> None:
        """Re-initialise one vehicle's observers from its measured state (a rejoin)."""
        sample = views[sysid].sample
        if sample is None:
            return
        i = self.sysids.index(sysid)
        pos = np.asarray(sample.extrapolated_ne(t_mono_s)) - self.centre_ne
        self.ctl.reset_vehicle(i, pos, sample.vel_ned_mps[:2])

    def resync_reference(self, views: Mapping[int, VehicleView], t_mono_s: float, handback_s: float) -> None:
        """The leader is back (or the fleet resumed): move the reference's phase to the leader's
        measured position and, if the followers were flying the virtual leader, hand them back to the
        leader over ``handback_s`` (see :meth:`FormationController.resync_phase`)."""
        sample = views[self.sysids[0]].sample
        if sample is None:
            return
        pos = np.asarray(sample.extrapolated_ne(t_mono_s)) - self.centre_ne
        self.ctl.resync_phase(pos, max(0, round(handback_s / self.dt)))

    def follower_sysid(self, k: int) -> int:
        """Sysid of follower ``k`` (1..N, the Topology's node k)."""
        return self.sysids[k]

    def follower_index(self, sysid: int) -> int:
        """Topology node of a follower's sysid (1..N)."""
        i = self.sysids.index(sysid)
        if i == 0:
            raise ValueError(f"sysid {sysid} is the leader")
        return i

    # -------------------------------------------------------------------------------- tick
    def tick(self, t_s: float, t_mono_s: float, views: Mapping[int, VehicleView]
             ) -> tuple[list[Setpoint], TickSnapshot]:
        """One tick at formation time ``t_s`` (its deadline ``t_mono_s`` on the link's clock).

        The per-vehicle work is one pass reading the views into plain lists and one pass building the
        setpoints and snapshots from ``tolist()`` rows; the math between is the controller's stacked
        numpy step over all vehicles (no per-vehicle arrays or numpy scalars in the loops)."""
        if not self.started:
            raise RuntimeError("FormationLoop.tick before start()")
        if self.last_t_s is not None:
            missed = round((t_s - self.last_t_s) / self.dt) - 1
            if missed > 0:  # the service skipped ticks (a stall): the controller's clock catches up
                self.ctl.coast(missed)
                self.coasted += missed
        valid = self._valid
        lt = self.link_timeout_s
        up_state = LinkState.UP
        cn, ce = self._centre
        rows: list[tuple[float, float]] = []
        seen: list[tuple[VehicleView, Any, bool]] = []
        for i, s in enumerate(self.sysids):
            view = views[s]
            sample = view.sample
            up = view.liveness.state is up_state
            seen.append((view, sample, up))
            if sample is None:
                valid[i] = False
                p = self.ctl.out.position(self.ctl.xhat[i])
                rows.append((float(p[0]), float(p[1])))
                continue
            fresh = up and t_mono_s - sample.rx_s <= lt
            valid[i] = fresh
            # a stale sample is moved along its velocity at most link_timeout_s: a lost vehicle's
            # error then stays what it was when it went silent, not a straight-line guess
            dt = (t_mono_s if fresh else min(t_mono_s, sample.t_s + lt)) - sample.t_s
            sp, sv = sample.pos_ned_m, sample.vel_ned_mps
            rows.append((sp[0] + sv[0] * dt - cn, sp[1] + sv[1] * dt - ce))
        y = np.array(rows)
        out = self.ctl.step(y, valid)
        self.last = out
        self.last_t_s = t_s
        self.ace.push(t_s, out.error)
        pos_ne = y + self.centre_ne
        slot_ne = out.slot + self.centre_ne
        sp_pos = (out.sp_pos + self.centre_ne).tolist()
        sp_vel = out.sp_vel.tolist()
        sp_acc = out.sp_acc.tolist()
        err_l = out.error.tolist()
        slot_l = slot_ne.tolist()
        pos_l = pos_ne.tolist()
        valid_l = valid.tolist()
        status = self.status
        active = Status.ACTIVE
        rejoining = Status.REJOINING  # flown too: pinned to the leader, converging on its slot
        guided = int(PlaneMode.GUIDED)
        atan2 = math.atan2
        max_extra = self.max_extrapolation_s
        setpoints: list[Setpoint] = []
        snaps: list[VehicleSnapshot] = []
        for i, s in enumerate(self.sysids):
            view, sample, up = seen[i]
            down = sample.pos_ned_m[2] if sample is not None else 0.0
            st = status[s]
            flown = valid_l[i] and (st is active or st is rejoining) and view.mode == guided
            if flown:
                vn, ve = sp_vel[i]
                an, ae = sp_acc[i]
                pn, pe = sp_pos[i]
                setpoints.append(Setpoint(s, (pn, pe, down), (vn, ve, 0.0), (an, ae, 0.0), atan2(ve, vn),
                                          t_mono_s, max_extra))
            p = pos_l[i]
            snaps.append(VehicleSnapshot(
                s, "leader" if i == 0 else "follower", st, up, view.liveness.age_s(t_mono_s), view.mode_name,
                view.armed, view.failsafe, flown, (p[0], p[1], down),
                sample.vel_ned_mps if sample is not None else _NAN3, tuple(slot_l[i]), tuple(err_l[i]),
            ))
        snap = TickSnapshot(t_s, self.k, tuple(snaps), self.topology, self.ace.value(),
                            self.ace.entries().copy(), self.ctl.virtual_leader,
                            error_ne_m=out.error, pos_ne_m=pos_ne, slot_ne_m=slot_ne)
        self.k += 1
        return setpoints, snap
