"""One simulated plane: the pure facade the MAVLink endpoint drives (no I/O, injected time).

Chain per step: autopilot (mode, failsafes, guidance) -> actuator command -> faults and saturation
(SIM_* parameters) -> dynamics (RK4). Events (mode changes, failsafes, parameter changes) are
returned by :meth:`SimVehicle.step`; those raised by calls between steps (set_mode, set_param, ...)
are queued and returned by the next step.

Time: ``step(t_s, dt_s)`` advances the vehicle from ``t_s - dt_s`` to ``t_s`` (``t_s`` is the caller's
"now"); steps longer than 20 ms are split into 20 ms sub-steps, each with a fresh autopilot command.
Failsafes are checked at every sub-step start and at ``t_s``.

Initial state: planes start airborne at the operating point (10*pi m/s), ARMED, in GUIDED, loitering
around their start position (ArduPlane's GUIDED entry target = current location) until the first
setpoint: the GCS streams setpoints at once, so no mode change or arming is needed. (ArduPilot SITL
starts disarmed on the ground; a plane that starts at 31 m/s in the air has no such phase.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

from protocol import ardupilot
from protocol.ardupilot import SUPPORTED_MODES, PlaneMode
from vehicle_sim.model import dynamics
from vehicle_sim.model.autopilot import (
    SEV_INFO,
    SEV_NOTICE,
    SEV_WARNING,
    Autopilot,
    GuidanceGains,
    Setpoint,
    VehicleEvent,
)
from vehicle_sim.model.dynamics import DEFAULT_AIRFRAME, ActuatorCommand, AirframeParams, PlaneState
from vehicle_sim.model.faults import FAULT_PARAM_NAMES, FaultConfig
from vehicle_sim.model.faults import apply as apply_faults
from vehicle_sim.model.params import ParamError, ParamStore

__all__ = ["FORMATION_HEADING_DEG", "GRAVITY_MPS2", "Setpoint", "SimVehicle", "Telemetry", "VehicleEvent",
           "line_formation"]

GRAVITY_MPS2 = 9.80665
#: Longest integration sub-step (s).
MAX_SUBSTEP_S = 0.02

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Telemetry:
    """Snapshot for the endpoint's LOCAL_POSITION_NED / GLOBAL_POSITION_INT / ATTITUDE / VFR_HUD.

    ``roll_rad`` is the coordinated-turn bank angle ``atan(V r / g)`` (display only; positive = right
    turn), ``pitch_rad`` = 0. ``thrust_n``/``beta_rad`` are after faults and saturation,
    ``thrust_cmd_n``/``beta_cmd_rad`` before. ``failsafe`` is ``"gcs"`` while the GCS failsafe is on.
    """

    t_s: float
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    yawspeed_radps: float
    airspeed_mps: float
    groundspeed_mps: float
    heading_deg: float
    throttle_pct: float
    thrust_n: float
    beta_rad: float
    thrust_cmd_n: float
    beta_cmd_rad: float
    mode: int
    armed: bool
    setpoint: Setpoint | None
    link_cut: bool
    failsafe: str | None
    alt_m: float = 0.0
    stalled: bool = False
    #: Home (RTL target, HOME_POSITION) in the local NED frame (m from the origin).
    home_ned_m: Vec3 = (0.0, 0.0, 0.0)


_TELEMETRY_FIELDS = frozenset(f.name for f in fields(Telemetry))
_new_object = object.__new__


def _make_telemetry(values: dict[str, Any]) -> Telemetry:
    """A Telemetry from every field's value, without the frozen ``__init__`` (22 ``object.__setattr__``
    calls, most of the cost of a snapshot taken 50 times a second per vehicle); same object,
    still frozen. ``values`` must name every field (tests check :meth:`SimVehicle.telemetry`)."""
    obj: Telemetry = _new_object(Telemetry)
    obj.__dict__.update(values)
    return obj


class SimVehicle:
    """A simulated ArduPlane-like vehicle (see module doc for time and initial-state conventions)."""

    def __init__(
        self,
        sysid: int,
        params: ParamStore | None = None,
        initial: PlaneState | None = None,
        airframe: AirframeParams = DEFAULT_AIRFRAME,
        t0_s: float = 0.0,
        gains: GuidanceGains | None = None,
    ) -> None:
        if not (1 <= int(sysid) <= 255):
            raise ValueError(f"sysid must be in 1..255, got {sysid}")
        self.sysid = int(sysid)
        self.params = params if params is not None else ParamStore()
        self.params.set(ardupilot.SYSID_THISMAV, self.sysid)
        self.airframe = airframe
        self.state = initial if initial is not None else PlaneState(
            0.0, 0.0, 100.0, airframe.cruise_speed_mps, 0.0
        )
        self.t_s = float(t0_s)
        self.boot_s = float(t0_s)
        self.autopilot = Autopilot(self.params, airframe, gains)
        self.autopilot.reset_position_targets(self.state)
        self._pending: list[VehicleEvent] = []
        self._faults = FaultConfig.from_params(self.params, now_s=self.t_s, boot_s=self.boot_s)
        trim = ActuatorCommand(airframe.cruise_thrust_n, 0.0)
        self._cmd = trim
        self._applied = trim
        self._param_time: float | None = None
        #: Timed link cut (SIM_LINK_CUT_S): silent for vehicle times in (start, end].
        self._timed_cut: tuple[float, float] | None = None
        #: Home in the local NED frame (m): the origin (the fleet's home location) at boot.
        self.home_ned_m: Vec3 = (0.0, 0.0, 0.0)
        # Home is set at boot, before any GCS listens, so it is not announced then (GCSs ask for it:
        # MAVProxy with GET_HOME_POSITION, QGC/MAVSDK with REQUEST_MESSAGE); each later change is.
        self._home_changed = False
        self.params.subscribe(self._on_param)

    # ---------------------------------------------------------------------------------- state

    @property
    def mode(self) -> int:
        return self.autopilot.mode

    @property
    def armed(self) -> bool:
        return self.autopilot.armed

    @property
    def link_cut(self) -> bool:
        """SIM_LINK_CUT, or inside a SIM_LINK_CUT_S window (which starts at the step after the set, so
        the PARAM_VALUE echo of the set still goes out)."""
        tc = self._timed_cut
        return self._faults.link_cut or (tc is not None and tc[0] < self.t_s <= tc[1])

    @property
    def faults(self) -> FaultConfig:
        return self._faults

    @property
    def last_command(self) -> ActuatorCommand:
        """Autopilot output of the last sub-step (before faults)."""
        return self._cmd

    @property
    def last_applied(self) -> ActuatorCommand:
        """Actuator output of the last sub-step (after faults and saturation)."""
        return self._applied

    # ----------------------------------------------------------------------------------- step

    def step(self, t_s: float, dt_s: float) -> list[VehicleEvent]:
        """Advance from ``t_s - dt_s`` to ``t_s``; returns the events since the previous step."""
        if not (math.isfinite(t_s) and math.isfinite(dt_s)) or dt_s < 0.0:
            raise ValueError(f"step needs finite t_s and dt_s >= 0, got t_s={t_s}, dt_s={dt_s}")
        events, self._pending = self._pending, []
        n = max(1, math.ceil(dt_s / MAX_SUBSTEP_S - 1e-9)) if dt_s > 0.0 else 0
        h = dt_s / n if n else 0.0
        t_start = t_s - dt_s
        ap = self.autopilot
        af = self.airframe
        rk4, make_state = dynamics.rk4_scalar, dynamics.make_state
        for k in range(n):
            tk = t_start + k * h
            st = self.state
            fs = ap.check_failsafes(tk, st)
            if fs:
                events += fs
            cmd = self._cmd = ap.command(tk, st)
            u = self._applied = apply_faults(self._faults, cmd, tk)
            north, east, v, psi = rk4(st.north_m, st.east_m, st.speed_mps, st.psi_v_rad,
                                      u.thrust_n, u.beta_rad, h, af)
            self.state = make_state(north, east, st.alt_m, v, psi)
        self.t_s = t_s
        fs = ap.check_failsafes(t_s, self.state)
        if fs:
            events += fs
        tc = self._timed_cut
        if tc is not None and t_s > tc[1]:
            self.params.set(ardupilot.SIM_LINK_CUT_S, 0.0)  # the cut is over: back by itself
            events += self._pending
            self._pending = []
        return events

    def telemetry(self) -> Telemetry:
        """A snapshot of the current state (the formulas of PlaneState's properties, inlined)."""
        st = self.state
        af = self.airframe
        u = self._applied
        ap = self.autopilot
        v = st.speed_mps
        psi = st.psi_v_rad
        yaw_rate = -dynamics.psi_rate_scalar(v, u.thrust_n, u.beta_rad, af)
        yaw = (-psi + math.pi) % (2.0 * math.pi) - math.pi  # PlaneState.yaw_ned_rad
        mode = ap.mode
        throttle = 100.0 * u.thrust_n / af.thrust_max_n
        return _make_telemetry({
            "t_s": self.t_s,
            "pos_ned_m": (st.north_m, st.east_m, -st.alt_m),
            "vel_ned_mps": (v * math.cos(psi), -v * math.sin(psi), 0.0),
            "roll_rad": math.atan(v * yaw_rate / GRAVITY_MPS2),
            "pitch_rad": 0.0,
            "yaw_rad": yaw,
            "yawspeed_radps": yaw_rate,
            "airspeed_mps": v,
            "groundspeed_mps": v,
            "heading_deg": math.degrees(yaw) % 360.0,
            "throttle_pct": 100.0 if throttle > 100.0 else 0.0 if throttle < 0.0 else throttle,
            "thrust_n": u.thrust_n,
            "beta_rad": u.beta_rad,
            "thrust_cmd_n": self._cmd.thrust_n,
            "beta_cmd_rad": self._cmd.beta_rad,
            "mode": mode,
            "armed": ap.armed,
            "setpoint": ap.setpoint if mode == PlaneMode.GUIDED else None,
            "link_cut": self.link_cut,
            "failsafe": "gcs" if ap.gcs_failsafe else None,
            "alt_m": st.alt_m,
            "stalled": v < af.stall_speed_mps,
            "home_ned_m": self.home_ned_m,
        })

    # ------------------------------------------------------------------------------- commands

    def set_mode(self, mode: int, t_s: float) -> bool:
        """Switch mode; False (and no change) for modes not in SUPPORTED_MODES."""
        try:
            pmode = PlaneMode(int(mode))
        except ValueError:
            return False
        if pmode not in SUPPORTED_MODES:
            return False
        self._pending += self.autopilot.set_mode(int(pmode), t_s, self.state)
        return True

    def arm(self, armed: bool, t_s: float, force: bool = False) -> bool:
        """Arm/disarm. Disarming in flight (above stall speed) needs ``force``, as ArduPlane refuses it.

        A disarmed plane has its motor stopped and flies straight (P = 0, beta = 0); failsafes are off.
        """
        armed = bool(armed)
        if armed == self.autopilot.armed:
            return True
        if not armed and not force and self.state.speed_mps >= self.airframe.stall_speed_mps:
            return False
        self.autopilot.armed = armed
        self._pending.append(VehicleEvent(t_s, "arm", "Armed" if armed else "Disarmed", SEV_NOTICE))
        return True

    def on_setpoint(self, sp: Setpoint, t_s: float) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED: accepted only in GUIDED; refreshes the GUID_TIMEOUT timer."""
        return self.autopilot.on_setpoint(sp, t_s)

    def on_gcs_heartbeat(self, sysid: int, t_s: float) -> None:
        """A HEARTBEAT from a GCS; only MAV_GCS_SYSID counts for the GCS failsafe."""
        self._pending += self.autopilot.on_gcs_heartbeat(sysid, t_s)

    def reposition(self, north_m: float, east_m: float, alt_m: float | None, t_s: float) -> bool:
        """MAV_CMD_DO_REPOSITION: switch to GUIDED and loiter at (north, east). Altitude is held (ignored)."""
        if not (math.isfinite(north_m) and math.isfinite(east_m)):
            return False
        self._pending += self.autopilot.reposition(north_m, east_m, t_s, self.state)
        return True

    def set_home(self, home_ned_m: Vec3, t_s: float) -> bool:
        """MAV_CMD_DO_SET_HOME: home (the RTL target) at this local NED point; an RTL under way turns
        to it. False (no change) unless every component is finite."""
        n, e, d = (float(c) for c in home_ned_m)
        if not (math.isfinite(n) and math.isfinite(e) and math.isfinite(d)):
            return False
        self.home_ned_m = (n, e, d)
        self.autopilot.home_ne_m = (n, e)
        if self.autopilot.mode == PlaneMode.RTL:
            self.autopilot.loiter_center_ne_m = (n, e)
        self._home_changed = True
        return True

    def take_home_change(self) -> bool:
        """True once after each home change (:meth:`set_home`): time to send HOME_POSITION."""
        changed, self._home_changed = self._home_changed, False
        return changed

    def change_speed(self, speed_mps: float) -> bool:
        """MAV_CMD_DO_CHANGE_SPEED: cruise airspeed (LOITER/RTL/guided loiter), AIRSPEED_MIN..MAX."""
        p = self.params
        lo, hi = p.get(ardupilot.AIRSPEED_MIN), p.get(ardupilot.AIRSPEED_MAX)
        if not (math.isfinite(speed_mps) and lo <= speed_mps <= hi):
            return False
        self.autopilot.target_speed_mps = float(speed_mps)
        return True

    def set_param(self, name: str, value: float, t_s: float) -> float:
        """PARAM_SET: validate and store (ParamError if invalid); fault parameters act at once."""
        spec = self.params.spec(name)
        checked = self.params.validate(spec.name, value)  # NaN/inf/range first: ParamError, never a crash
        if spec.name == ardupilot.SYSID_THISMAV and checked != self.sysid:
            raise ParamError(f"{ardupilot.SYSID_THISMAV} is read-only in the simulator (is {self.sysid})")
        self._param_time = t_s
        try:
            return self.params.set(spec.name, value)
        finally:
            self._param_time = None

    def _on_param(self, name: str, value: float) -> None:
        t = self._param_time if self._param_time is not None else self.t_s
        self._pending.append(VehicleEvent(t, "param", f"{name} = {value:g}"[:50], SEV_INFO))
        if name == ardupilot.SIM_LINK_CUT_S:
            was = self._timed_cut is not None
            self._timed_cut = (t, t + value) if value > 0.0 else None
            if self._timed_cut is not None:
                msg = f"SIM link cut for {value:g} s"
                self._pending.append(VehicleEvent(t, "link_cut", msg, SEV_WARNING))
            elif was:
                self._pending.append(VehicleEvent(t, "link_cut", "SIM link restored", SEV_WARNING))
        if name in FAULT_PARAM_NAMES:
            was_cut = self._faults.link_cut
            self._faults = FaultConfig.from_params(self.params, now_s=t, boot_s=self.boot_s)
            if self._faults.link_cut != was_cut:
                text = "SIM link cut" if self._faults.link_cut else "SIM link restored"
                self._pending.append(VehicleEvent(t, "link_cut", text, SEV_WARNING))


#: Start heading of the line formation preset (deg, NED, clockwise from north): south-west, so that
#: the paper's follower offsets h_i = (10 i, 10 i) (north-east of the leader) are behind it.
FORMATION_HEADING_DEG = 225.0


def line_formation(
    count: int,
    spacing_m: float = 10.0,
    home_alt_m: float = 100.0,
    speed_mps: float = 10.0 * math.pi,
    offsets_xz_m: Sequence[tuple[float, float]] | None = None,
    heading_deg: float = FORMATION_HEADING_DEG,
) -> list[PlaneState]:
    """Initial states of the paper's formation: index 0 = leader (sysid 1), then followers 1..count-1.

    Follower i starts at ``x_0 + h_i`` with the paper's offsets ``h_i = (spacing i, spacing i)`` in
    the paper's (x, z) = (north, east): ``spacing*i`` m north and ``spacing*i`` m east of the leader,
    which is at the origin. Every vehicle flies at ``speed_mps`` (the operating point, 10*pi m/s) on
    the common heading ``heading_deg`` (NED, clockwise from north; ``psi_V = -yaw`` in the paper's
    convention). The default, 225 deg (south-west), points the leader away from the followers: the
    line trails behind the leader along its track, as the paper's scenario starts ("in line
    formation behind the leader"), and each follower is 10*sqrt(2) m behind the one ahead of it.
    (``heading_deg=0`` flies north, with the followers ahead of and to the right of the leader.)
    ``offsets_xz_m`` overrides the offsets (one (x, z) pair per follower).
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if offsets_xz_m is not None and len(offsets_xz_m) != count - 1:
        raise ValueError(f"offsets_xz_m needs {count - 1} entries, got {len(offsets_xz_m)}")
    if not math.isfinite(heading_deg):
        raise ValueError(f"heading_deg must be finite, got {heading_deg}")
    psi_v = ardupilot.wrap_pi(ardupilot.psi_v_from_yaw(math.radians(heading_deg)))  # 225 deg -> 3 pi / 4
    states = []
    for i in range(count):
        if i == 0:
            dx, dz = 0.0, 0.0
        elif offsets_xz_m is not None:
            dx, dz = offsets_xz_m[i - 1]
        else:
            dx, dz = spacing_m * i, spacing_m * i
        states.append(PlaneState(float(dx), float(dz), float(home_alt_m), float(speed_mps), psi_v))
    return states
