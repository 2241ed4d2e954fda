"""Autopilot of the simulated plane (pure): modes, guidance to (P, beta), failsafes.

Output is the actuator command BEFORE faults; :mod:`vehicle_sim.model.faults` acts on it afterwards.
Time is injected: every method takes the vehicle time ``t_s``.

Modes (ArduPlane numbers, :class:`protocol.mavlink.PlaneMode`)
--------------------------------------------------------------
* MANUAL (0): trim command, ``P = cruise_thrust_n`` (10 N), ``beta = 0``: straight flight converging to V0.
* LOITER (12): circle the point where LOITER was entered at ``WP_LOITER_RAD`` (positive clockwise, as
  ArduPlane) at the cruise airspeed (``AIRSPEED_CRUISE`` or the last DO_CHANGE_SPEED).
* RTL (11): fly to home (the NED origin) and loiter there at ``WP_LOITER_RAD`` (ArduPlane's RTL with
  ``RTL_RADIUS = 0``; the altitude is held, there is no vertical channel).
* GUIDED (15): on entry (and until the first setpoint) loiter at the entry point, like ArduPlane's
  ``ModeGuided::_enter`` (guided WP = current location). Then, per accepted setpoint:

  - position + velocity (``|v| >= 1 m/s``), or velocity only: track the moving reference (below);
  - position only (or ``|v| < 1 m/s``, a fixed wing cannot hover): loiter at that point (also what
    MAV_CMD_DO_REPOSITION does);
  - the down component and the yaw fields are ignored (altitude held, heading follows the velocity).

Tracking law (GUIDED stream)
----------------------------
The reference is extrapolated from the last setpoint over its age (``p + v dt + a dt^2/2``, |dt| at
most 1 s; dt < 0 when a setpoint is stamped after the state it acts on, e.g. received just before
the step), so 50 Hz setpoints are flown smoothly at 100 Hz. With ``e_p = p_sp - p``::

    v_des = v_sp + sat_15mps(k_p e_p)                    k_p = 0.3 1/s
    a_t   = a_ff . t + k_v (|v_des| - V)                 k_v = 0.8 1/s   (along track)
    r     = (a_ff . n) / V + k_v wrap(chi(v_des) - chi)  (turn rate, NED yaw rate, rad/s)

(t, n: unit tangent and right normal of the velocity, chi: NED course). For small errors this is the
linear law ``a = a_ff + k_v k_p e_p + k_v (v_sp - v)``: a second-order loop per axis with
``omega_n = sqrt(0.24) = 0.49 rad/s`` and damping 0.82; the polar form keeps a sensible turn for
errors of any size (a reference behind the plane makes it turn, not stall). ``|v_des|`` is clamped
to [AIRSPEED_MIN, AIRSPEED_MAX]. Without acceleration feedforward in the setpoint, ``a_ff`` is
estimated from consecutive velocity setpoints (finite difference, first-order filter of 0.2 s),
otherwise a 200 m circle would need a 65 m steady position error to supply the centripetal
acceleration by feedback alone.

Actuator mapping (inverts the model of :mod:`vehicle_sim.model.dynamics`)::

    P    = clip(m a_t + X(V, beta), 0, thrust_max_n = 45 N)
    beta = clip(-m V r / (P + Y_beta), +-1 rad)          (psi_V' = -r)

so the largest turn rate is ``(P + Y_beta) / (m V)`` = 0.32 rad/s at V0 (radius 99 m), and the
along-track acceleration lies in [-X/m, (45 N - X)/m] = [-1, +3.5] m/s^2 at V0 (no reverse thrust).

Failsafes (ArduPlane semantics)
-------------------------------
* GUIDED setpoint timeout: once a velocity/acceleration setpoint stream has started in the current
  GUIDED session, no setpoint for more than ``GUID_TIMEOUT`` s switches to LOITER at the current
  position (events ``guided_timeout`` and ``mode``). Before the first setpoint, and for position-only
  targets, there is no timeout (ArduPilot applies GUID_TIMEOUT to velocity/acceleration/attitude
  control only). To resume, the GCS sets GUIDED again.
* GCS failsafe: with ``FS_GCS_ENABL = 1``, armed, and once a HEARTBEAT from ``MAV_GCS_SYSID`` has been
  seen (ArduPlane does not trigger before it has heard the GCS), no such heartbeat for more than
  ``FS_LONG_TIMEOUT`` s triggers the long failsafe (event ``failsafe``), action ``FS_LONG_ACTN``:

  - 1 RTL: switch to RTL (unless already in RTL);
  - 0 continue: GUIDED/LOITER/RTL continue (ArduPlane continues "auto" modes), MANUAL -> RTL;
  - 2 glide: ArduPlane switches to FBWA with the throttle closed; FBWA is not simulated, so the
    vehicle holds a LOITER at its current position instead (a hold without going home).

  When heartbeats return the failsafe clears (event ``failsafe_clear``) and, as ArduPlane's
  ``failsafe_long_off_event`` does, the mode is NOT restored: the vehicle stays in the failsafe mode
  until the operator/GCS changes it. Setting ``FS_GCS_ENABL = 0`` while active clears it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol import ardupilot
from protocol.ardupilot import PlaneMode
from vehicle_sim.model.dynamics import (
    DEFAULT_AIRFRAME,
    ActuatorCommand,
    AirframeParams,
    PlaneState,
    make_command,
)
from vehicle_sim.model.params import ParamStore

__all__ = [
    "MIN_LOITER_RADIUS_M",
    "Autopilot",
    "GuidanceGains",
    "Setpoint",
    "VehicleEvent",
]

#: MAV_SEVERITY numbers (MAVLink common.xml).
SEV_CRITICAL = 2
SEV_WARNING = 4
SEV_NOTICE = 5
SEV_INFO = 6

#: Loiter radii below this are flown at this radius (m).
MIN_LOITER_RADIUS_M = 10.0
#: Below this setpoint speed (m/s) a position+velocity setpoint is a loiter target.
HOVER_SPEED_MPS = 1.0

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Setpoint:
    """A GUIDED setpoint in local NED (the fields a SET_POSITION_TARGET_LOCAL_NED type mask enables).

    ``None`` means "ignored". The down components and ``yaw_rad`` are recorded but not flown.
    """

    pos_ned_m: Vec3 | None
    vel_ned_mps: Vec3 | None
    acc_ned_mps2: Vec3 | None
    yaw_rad: float | None = None


@dataclass(frozen=True)
class VehicleEvent:
    """Something the operator should hear about: ``text`` (<= 50 chars) fits a STATUSTEXT."""

    t_s: float
    kind: str
    text: str
    severity: int

    def __post_init__(self) -> None:
        if len(self.text) > 50:
            object.__setattr__(self, "text", self.text[:50])


@dataclass(frozen=True)
class GuidanceGains:
    """Guidance gains and limits (see module doc)."""

    #: k_p: velocity correction per metre of position error (1/s).
    pos_gain_1ps: float = 0.3
    #: k_v: acceleration per m/s of speed error and turn rate per rad of course error (1/s).
    vel_gain_1ps: float = 0.8
    #: Largest velocity correction from the position error (m/s).
    max_pos_correction_mps: float = 15.0
    #: Loiter: course offset atan(radial error / L) toward the circle (m).
    loiter_lookahead_m: float = 80.0
    #: Filter time constant of the acceleration estimated from velocity setpoints (s).
    acc_estimate_tau_s: float = 0.2
    #: Setpoints are extrapolated at most this long (s).
    max_extrapolation_s: float = 1.0
    #: Sideslip command limit (rad): the paper's saturation bound.
    beta_max_rad: float = 1.0


@dataclass(frozen=True)
class _Stream:
    """A setpoint being tracked: reference at time ``t_s`` and its acceleration (given or estimated)."""

    t_s: float
    pos: tuple[float, float] | None
    vel: tuple[float, float]
    acc: tuple[float, float]
    acc_given: bool


_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _clip(x: float, lo: float, hi: float) -> float:
    """np.clip for one float (NaN passes through, as np.clip does)."""
    return lo if x < lo else hi if x > hi else float(x)


class _ParamCache:
    """The parameters the per-step code reads, as plain attributes; rebuilt when the store's
    ``version`` changes (a ``ParamStore.get`` per read was a tenth of a vehicle step)."""

    __slots__ = ("airspeed_cruise", "airspeed_max", "airspeed_min", "fs_enabled", "fs_timeout_s",
                 "guid_timeout_s", "loiter_radius_m", "version")

    def __init__(self, params: ParamStore) -> None:
        g = params.get
        self.version = params.version
        self.guid_timeout_s = g(ardupilot.GUID_TIMEOUT)
        self.fs_enabled = int(g(ardupilot.FS_GCS_ENABL)) == 1
        self.fs_timeout_s = g(ardupilot.FS_LONG_TIMEOUT)
        self.airspeed_cruise = g(ardupilot.AIRSPEED_CRUISE)
        self.airspeed_min = g(ardupilot.AIRSPEED_MIN)
        self.airspeed_max = g(ardupilot.AIRSPEED_MAX)
        self.loiter_radius_m = float(g(ardupilot.WP_LOITER_RAD))


def _finite(v: Vec3 | None) -> bool:
    """A vector that can be flown: present, with every component finite (one NaN and it is ignored)."""
    return v is not None and len(v) >= 2 and all(math.isfinite(float(c)) for c in v)


class Autopilot:
    """Mode logic, failsafes and guidance of one vehicle. Mutable, pure (no I/O, injected time)."""

    def __init__(
        self,
        params: ParamStore,
        airframe: AirframeParams = DEFAULT_AIRFRAME,
        gains: GuidanceGains | None = None,
        home_ne_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.params = params
        self.airframe = airframe
        self.gains = gains if gains is not None else GuidanceGains()
        self.home_ne_m = home_ne_m
        self.mode: int = int(PlaneMode.GUIDED)
        self.armed = True
        self.loiter_center_ne_m: tuple[float, float] = (0.0, 0.0)
        self.target_speed_mps: float | None = None  # DO_CHANGE_SPEED; None = AIRSPEED_CRUISE
        self.setpoint: Setpoint | None = None
        self._stream: _Stream | None = None
        self._last_setpoint_t: float | None = None
        self._gcs_last_hb_t: float | None = None
        self.gcs_failsafe = False
        self.guided_timed_out = False
        self._last_beta = 0.0
        self._pc = _ParamCache(params)
        # airframe constants of the per-step formulas (the airframe is frozen)
        self._cd = airframe.drag_coeff_kg_per_m
        self._v_floor = af_guard(airframe)

    def _p(self) -> _ParamCache:
        pc = self._pc
        if pc.version != self.params.version:
            pc = self._pc = _ParamCache(self.params)
        return pc

    # ----------------------------------------------------------------------------- mode control

    def reset_position_targets(self, state: PlaneState) -> None:
        """Initial GUIDED loiter around the current position (used at start-up)."""
        self.loiter_center_ne_m = (state.north_m, state.east_m)
        self.setpoint = None
        self._stream = None
        self._last_setpoint_t = None

    def set_mode(self, mode: int, t_s: float, state: PlaneState, reason: str = "") -> list[VehicleEvent]:
        """Enter ``mode`` (caller checked it is supported). Same mode again: no re-entry, no event."""
        mode = int(mode)
        if mode == self.mode:
            return []
        self.mode = mode
        self.guided_timed_out = False
        if mode in (PlaneMode.GUIDED, PlaneMode.LOITER):
            self.reset_position_targets(state)
        elif mode == PlaneMode.RTL:
            self.loiter_center_ne_m = self.home_ne_m
            self.setpoint = None
            self._stream = None
        else:
            self.setpoint = None
            self._stream = None
        text = f"Mode {ardupilot.mode_name(mode)}" + (f" ({reason})" if reason else "")
        return [VehicleEvent(t_s, "mode", text, SEV_INFO)]

    def on_setpoint(self, sp: Setpoint, t_s: float) -> bool:
        """Accept a setpoint in GUIDED only (ArduPilot); refreshes the GUID_TIMEOUT timer."""
        if self.mode != PlaneMode.GUIDED:
            return False
        has_pos = _finite(sp.pos_ned_m)
        has_vel = _finite(sp.vel_ned_mps)
        has_acc = _finite(sp.acc_ned_mps2)
        if not (has_pos or has_vel):
            return False
        assert sp.pos_ned_m is not None or sp.vel_ned_mps is not None
        pos = (float(sp.pos_ned_m[0]), float(sp.pos_ned_m[1])) if has_pos and sp.pos_ned_m else None
        vel = (float(sp.vel_ned_mps[0]), float(sp.vel_ned_mps[1])) if has_vel and sp.vel_ned_mps else None
        # what is flown: a vector that is not used is recorded as ignored (POSITION_TARGET_LOCAL_NED)
        self.setpoint = Setpoint(sp.pos_ned_m if has_pos else None, sp.vel_ned_mps if has_vel else None,
                                 sp.acc_ned_mps2 if has_acc else None, sp.yaw_rad)
        if vel is None or (pos is not None and math.hypot(*vel) < HOVER_SPEED_MPS):
            # position target: loiter there, no timeout
            assert pos is not None
            self.loiter_center_ne_m = pos
            self._stream = None
            self._last_setpoint_t = None
            return True
        if has_acc and sp.acc_ned_mps2 is not None:
            acc = (float(sp.acc_ned_mps2[0]), float(sp.acc_ned_mps2[1]))
            given = True
        else:
            acc, given = self._estimate_acc(vel, t_s)
        self._stream = _Stream(t_s, pos, vel, acc, given)
        self._last_setpoint_t = t_s
        return True

    def _estimate_acc(self, vel: tuple[float, float], t_s: float) -> tuple[tuple[float, float], bool]:
        prev = self._stream
        if prev is None:
            return (0.0, 0.0), False
        dt = t_s - prev.t_s
        if not (1e-4 < dt <= 1.0):
            return prev.acc if 0.0 <= dt <= 1e-4 else (0.0, 0.0), False
        raw = ((vel[0] - prev.vel[0]) / dt, (vel[1] - prev.vel[1]) / dt)
        alpha = dt / (self.gains.acc_estimate_tau_s + dt)
        est = (prev.acc[0] + alpha * (raw[0] - prev.acc[0]), prev.acc[1] + alpha * (raw[1] - prev.acc[1]))
        return est, False

    def reposition(self, north_m: float, east_m: float, t_s: float, state: PlaneState) -> list[VehicleEvent]:
        """MAV_CMD_DO_REPOSITION: GUIDED, loiter at (north, east)."""
        events = self.set_mode(PlaneMode.GUIDED, t_s, state, "reposition")
        self.loiter_center_ne_m = (float(north_m), float(east_m))
        self.setpoint = Setpoint((float(north_m), float(east_m), -state.alt_m), None, None)
        self._stream = None
        self._last_setpoint_t = None
        return events

    def on_gcs_heartbeat(self, sysid: int, t_s: float) -> list[VehicleEvent]:
        if int(sysid) != int(self.params.get(ardupilot.MAV_GCS_SYSID)):
            return []
        self._gcs_last_hb_t = t_s
        if self.gcs_failsafe:
            self.gcs_failsafe = False
            return [VehicleEvent(t_s, "failsafe_clear", "GCS Failsafe Cleared", SEV_WARNING)]
        return []

    # ------------------------------------------------------------------------------- failsafes

    def check_failsafes(self, t_s: float, state: PlaneState) -> list[VehicleEvent]:
        """Evaluate the GUIDED timeout and the GCS failsafe at ``t_s``."""
        events: list[VehicleEvent] = []
        p = self._p()
        if (
            self.mode == PlaneMode.GUIDED
            and self._stream is not None
            and self._last_setpoint_t is not None
            and t_s - self._last_setpoint_t > p.guid_timeout_s
        ):
            events.append(VehicleEvent(t_s, "guided_timeout", "Guided timeout: LOITER", SEV_WARNING))
            events += self.set_mode(PlaneMode.LOITER, t_s, state, "guided timeout")
            self.guided_timed_out = True
        enabled = p.fs_enabled
        if self.gcs_failsafe and not enabled:
            self.gcs_failsafe = False
            events.append(VehicleEvent(t_s, "failsafe_clear", "GCS Failsafe disabled", SEV_WARNING))
        if (
            enabled
            and self.armed
            and not self.gcs_failsafe
            and self._gcs_last_hb_t is not None
            and t_s - self._gcs_last_hb_t > p.fs_timeout_s
        ):
            self.gcs_failsafe = True
            events += self._long_failsafe_action(t_s, state)
        return events

    def _long_failsafe_action(self, t_s: float, state: PlaneState) -> list[VehicleEvent]:
        action = int(self.params.get(ardupilot.FS_LONG_ACTN))
        target: int | None
        if action == 2:
            target = None if self.mode == PlaneMode.LOITER else int(PlaneMode.LOITER)
        elif action == 1:
            target = None if self.mode == PlaneMode.RTL else int(PlaneMode.RTL)
        else:
            target = int(PlaneMode.RTL) if self.mode == PlaneMode.MANUAL else None
        name = ardupilot.mode_name(target if target is not None else self.mode)
        events = [VehicleEvent(t_s, "failsafe", f"GCS Failsafe On: {name}", SEV_CRITICAL)]
        if target is not None:
            events += self.set_mode(target, t_s, state, "GCS failsafe")
        return events

    # -------------------------------------------------------------------------------- guidance

    def cruise_speed_mps(self) -> float:
        v = self.target_speed_mps
        p = self._p()
        if v is None:
            v = p.airspeed_cruise
        return float(_clip(v, p.airspeed_min, p.airspeed_max))

    def command(self, t_s: float, state: PlaneState) -> ActuatorCommand:
        """Actuator command (before faults) for the current mode at ``t_s``."""
        af = self.airframe
        if not self.armed:
            return make_command(0.0, 0.0)
        if self.mode == PlaneMode.MANUAL:
            return make_command(af.cruise_thrust_n, 0.0)
        if self.mode == PlaneMode.GUIDED and self._stream is not None:
            a_t, rate = self._track(t_s, state, self._stream)
        else:
            a_t, rate = self._loiter(state, self.loiter_center_ne_m)
        return self._to_actuators(state, a_t, rate)

    def _track(self, t_s: float, state: PlaneState, s: _Stream) -> tuple[float, float]:
        # Plain-float arithmetic (the per-step hot path); same formulas as the module doc.
        g = self.gains
        # signed: a setpoint stamped after the state time (sent just before the step) is moved back
        ext = g.max_extrapolation_s
        dt = _clip(t_s - s.t_s, -ext, ext)
        an, ae = s.acc
        vn0, ve0 = s.vel
        vdn = vn0 + an * dt
        vde = ve0 + ae * dt
        chi = (math.pi - state.psi_v_rad) % _TWO_PI - math.pi  # state.yaw_ned_rad, inlined
        c, si = math.cos(chi), math.sin(chi)
        if s.pos is not None:
            half_dt2 = 0.5 * dt * dt
            kp = g.pos_gain_1ps
            cn = kp * (s.pos[0] + vn0 * dt + an * half_dt2 - state.north_m)
            ce = kp * (s.pos[1] + ve0 * dt + ae * half_dt2 - state.east_m)
            norm = math.hypot(cn, ce)
            if norm > g.max_pos_correction_mps:
                scale = g.max_pos_correction_mps / norm
                cn *= scale
                ce *= scale
            vdn += cn
            vde += ce
        p = self._p()
        speed = math.hypot(vdn, vde)
        speed_des = _clip(speed, p.airspeed_min, p.airspeed_max)
        chi_des = math.atan2(vde, vdn) if speed > 1e-6 else chi
        v = max(state.speed_mps, self._v_floor)
        kv = g.vel_gain_1ps
        a_t = (an * c + ae * si) + kv * (speed_des - state.speed_mps)
        rate = (an * -si + ae * c) / v + kv * _wrap(chi_des - chi)
        return a_t, rate

    def _loiter(self, state: PlaneState, center: tuple[float, float]) -> tuple[float, float]:
        g = self.gains
        rad = self._p().loiter_radius_m
        direction = 1.0 if rad >= 0.0 else -1.0  # +1 clockwise seen from above (ArduPlane sign)
        r_abs = max(abs(rad), MIN_LOITER_RADIUS_M)
        dn = state.north_m - center[0]
        de = state.east_m - center[1]
        d = math.hypot(dn, de)
        chi = (math.pi - state.psi_v_rad) % _TWO_PI - math.pi  # state.yaw_ned_rad, inlined
        v_c = self.cruise_speed_mps()
        v = max(state.speed_mps, self._v_floor)
        if d < 1e-6:
            chi_des = chi
            ff = 0.0
        else:
            bearing = math.atan2(de, dn)
            e_r = d - r_abs
            chi_des = bearing + direction * (0.5 * math.pi + math.atan(e_r / g.loiter_lookahead_m))
            ff = direction * v / r_abs * max(0.0, 1.0 - abs(e_r) / r_abs)
        a_t = g.vel_gain_1ps * (v_c - state.speed_mps)
        rate = ff + g.vel_gain_1ps * _wrap(chi_des - chi)
        return a_t, rate

    def _to_actuators(self, state: PlaneState, a_t: float, yaw_rate: float) -> ActuatorCommand:
        af = self.airframe
        speed = state.speed_mps
        v = max(speed, af.min_speed_guard_mps)
        lb = self._last_beta
        # af.drag_n(speed, lb), inlined
        thrust = af.mass_kg * a_t + self._cd * speed * abs(speed) + af.sideslip_drag_n_per_rad2 * lb * lb
        thrust = _clip(thrust, 0.0, af.thrust_max_n)
        beta = -af.mass_kg * v * yaw_rate / (thrust + af.side_force_n_per_rad)
        bmax = self.gains.beta_max_rad
        beta = _clip(beta, -bmax, bmax)
        self._last_beta = beta
        return make_command(thrust, beta)


def af_guard(af: AirframeParams) -> float:
    """Speed floor (m/s) used when dividing by the airspeed in guidance: the stall speed."""
    return max(af.stall_speed_mps, af.min_speed_guard_mps)
