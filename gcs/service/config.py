"""``gcs serve`` configuration: one TOML file parsed once, at the edge, into frozen pydantic models.

Every table rejects unknown keys, so a typo is an error naming the field. See ``gcs/serve_example.toml``.
Addresses follow the network rule: loopback only unless ``link.allow_remote = true``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from gcs.control.setpoint import AccelLimits
from gcs.links.gap_model import GapModelConfig
from protocol.net import is_loopback_host, parse_host_port

__all__ = [
    "ControlSection",
    "FleetSection",
    "GateSection",
    "LinkSection",
    "SecuritySection",
    "ServeConfig",
    "ServeConfigError",
    "load_serve_config",
]

_Strict = ConfigDict(extra="forbid", frozen=True)


class ServeConfigError(ValueError):
    """A config file or option that cannot be used; the message names the file and the field."""


def _check_addr(text: str, allow_remote: bool, listen: bool) -> str:
    host, _ = parse_host_port(text, allow_port_zero=listen)
    if not allow_remote and not is_loopback_host(host):
        raise ValueError(f"{text!r} is not loopback; set link.allow_remote = true (--allow-remote) to use "
                         "other hosts")
    return text


class LinkSection(BaseModel):
    """The fleet link: one UDP endpoint for every vehicle, the tool forwarding port, the tlog."""

    model_config = _Strict
    allow_remote: bool = Field(False, description="allow non-loopback addresses (network rule)")
    listen: str = Field("127.0.0.1:14550", description="HOST:PORT the GCS listens on (vehicle-sim --out); "
                        "port 0 = ephemeral")
    gcs_sysid: int = Field(255, ge=1, le=255, description="our MAVLink system id (vehicles' MAV_GCS_SYSID)")
    gcs_compid: int = Field(190, ge=1, le=255,
                            description="our component id (190 = MAV_COMP_ID_MISSIONPLANNER)")
    heartbeat_hz: float = Field(1.0, gt=0.0, le=50.0, description="GCS HEARTBEAT rate, Hz")
    telemetry_hz: float = Field(50.0, gt=0.0, le=200.0,
                                description="LOCAL_POSITION_NED rate asked of every vehicle, Hz")
    forward: str | list[str] | None = Field(
        "127.0.0.1:14551", description="HOST:PORT a MAVLink tool listens on (mavproxy.py "
        "--master=udpin:127.0.0.1:14551), or a list of them; the mirror goes only there, whoever sends to "
        "the forwarding socket; null = no forwarding")
    forward_read_only: bool = Field(False, description="drop every command a tool sends through the "
                                    "forwarding port (counted); the mirror goes on")
    tool_event_period_s: float = Field(5.0, gt=0.0, le=3600.0, description="a tool's commands are one "
                                       "tool_command event per this period per tool (the first at once), s")
    pin_switch_silent_s: float = Field(1.0, gt=0.0, le=600.0, description="a vehicle's pinned address "
                                       "moves (unsigned) only after it has been silent this long, s")
    pin_switch_frames: int = Field(10, ge=1, le=100_000, description="... and this many positions came "
                                   "from the one new address")
    pin_switch_span_s: float = Field(0.5, ge=0.0, le=600.0, description="... over at least this long, s")
    duplicate_event_period_s: float = Field(10.0, gt=0.0, le=3600.0, description="one duplicate_sysid "
                                            "event per vehicle per this period, s")
    tlog_dir: str | None = Field("logs", description="directory of the session tlog (both directions); "
                                 "null = no tlog")
    signing_key: str | None = Field(None, description="fleet signing key file (32 raw bytes, 64 hex chars "
                                    "or a passphrase, as vehicle-sim)")
    link_timeout_s: float = Field(0.25, gt=0.0, le=60.0,
                                  description="no valid message for this long: the link is lost, s; "
                                  "with link_adaptive the limit until each link's fit exists, and the most "
                                  "it is unless the link's own statistics demand more (up to "
                                  "link_timeout_max_s)")
    link_timeout_max_s: float = Field(0.5, gt=0.0, le=60.0, description="the adaptive limit's hard ceiling, "
                                      "s (raised to 5 periods for a link too slow for it)")
    link_adaptive: bool = Field(True, description="fit each link's silence limit to its own measured "
                                "inter-arrival gaps (gcs.links.gap_model), between link_timeout_floor_s "
                                "and link_timeout_max_s; off: the fixed link_timeout_s")
    link_timeout_floor_s: float = Field(0.12, gt=0.0, le=60.0,
                                        description="the adaptive limit never goes below this, s; above "
                                        "security.fleet_silence_s, so that a stalled fleet's links, all "
                                        "silent together, are one common-mode outage, not separate losses")
    link_loss_phi: float = Field(9.0, gt=0.0, le=30.0, description="adaptive limit: -log10 of the accepted "
                                 "probability that one gap of a live link exceeds it")
    link_gap_window: int = Field(512, ge=256, le=65536,
                                 description="adaptive limit: recent inter-arrival gaps it is fitted to")
    link_recover_s: float = Field(0.1, ge=0.0, le=60.0,
                                  description="messages again for this long: the link is up again "
                                  "(hysteresis), s")

    def gap_model(self) -> GapModelConfig | None:
        """The adaptive liveness model's parameters (None: the fixed link_timeout_s)."""
        if not self.link_adaptive:
            return None
        return GapModelConfig(floor_s=min(self.link_timeout_floor_s, self.link_timeout_s),
                              ceiling_s=self.link_timeout_s,
                              max_s=max(self.link_timeout_max_s, self.link_timeout_s), phi=self.link_loss_phi,
                              window=self.link_gap_window)

    @model_validator(mode="after")
    def _addresses(self) -> LinkSection:
        _check_addr(self.listen, self.allow_remote, listen=True)
        for fwd in self.forward_list:
            _check_addr(fwd, self.allow_remote, listen=False)
        return self

    @property
    def forward_list(self) -> list[str]:
        """The forwarding destinations (empty: no forwarding port)."""
        if self.forward is None:
            return []
        return [self.forward] if isinstance(self.forward, str) else list(self.forward)


class GateSection(BaseModel):
    """Telemetry plausibility (gcs/links/gate.py): the envelope of a fixed-wing sample and of a setpoint."""

    model_config = _Strict
    airspeed_min_mps: float = Field(12.0, gt=0.0, le=200.0, description="stall speed (documentation of "
                                    "the envelope; ground speed is not gated below: wind)")
    airspeed_max_mps: float = Field(45.0, gt=0.0, le=300.0, description="the vehicles' AIRSPEED_MAX: "
                                    "setpoint velocities are clamped to it, m/s")
    wind_max_mps: float = Field(15.0, ge=0.0, le=100.0, description="ground speed may exceed airspeed "
                                "by this much (telemetry speed envelope), m/s")
    accel_max_mps2: float = Field(15.0, gt=0.0, le=200.0, description="largest believable and commanded "
                                  "acceleration, m/s^2 (the airframe turns at ~1 g)")
    jump_margin_m: float = Field(5.0, ge=0.0, le=1e4, description="position noise allowance of a sample, m")
    persist_s: float = Field(0.5, ge=0.0, le=600.0, description="a new regime (a jump that keeps up) is "
                             "believed after this long of consistent samples, s")
    suspect_rejects: int = Field(10, ge=1, le=100_000, description="this many rejected samples ...")
    suspect_window_s: float = Field(5.0, gt=0.0, le=3600.0, description="... within this window flag "
                                    "the vehicle (implausible_telemetry), s")
    reach_margin_m: float = Field(300.0, ge=0.0, le=1e6, description="a follower setpoint lies within "
                                  "radius + largest offset + this of the circle centre, m")

    @model_validator(mode="after")
    def _speeds(self) -> GateSection:
        if self.airspeed_min_mps >= self.airspeed_max_mps:
            raise ValueError("airspeed_min_mps must be below airspeed_max_mps")
        return self


class FleetSection(BaseModel):
    """Which vehicles form the formation."""

    model_config = _Strict
    leader: int = Field(1, ge=1, le=254, description="sysid of the leader (the paper's UAV 0)")
    followers: list[int] = Field(default_factory=lambda: [2, 3, 4, 5], min_length=1, max_length=200,
                                 description="follower sysids in follower order (the paper's UAV 1..N)")
    startup_timeout_s: float = Field(30.0, gt=0.0, le=3600.0,
                                     description="wait this long for every vehicle at start-up, s")
    reacquire: bool = Field(False, description="set GUIDED on vehicles found in another mode (LOITER, RTL, "
                            "MANUAL) at start-up and on a rejoin; off: a failsafe is never overridden")

    @field_validator("followers")
    @classmethod
    def _ids(cls, v: list[int]) -> list[int]:
        if any(not 1 <= s <= 254 for s in v):
            raise ValueError("follower sysids must lie in 1..254")
        if len(set(v)) != len(v):
            raise ValueError("follower sysids must be distinct")
        return v

    @model_validator(mode="after")
    def _leader_not_follower(self) -> FleetSection:
        if self.leader in self.followers:
            raise ValueError(f"leader {self.leader} is also listed in followers")
        return self

    @property
    def sysids(self) -> list[int]:
        """Leader first, then the followers."""
        return [self.leader, *self.followers]


class ControlSection(BaseModel):
    """The control tick and the paper's design choices (the same fields as a scenario's [control])."""

    model_config = _Strict
    rate_hz: float = Field(50.0, ge=5.0, le=200.0, description="control tick rate, Hz")
    omega_rad_s: float = Field(math.pi / 20, gt=0.0, le=1.0, description="leader circle rate, rad/s "
                               "(pi/20 with 200 m: 10 pi m/s, the operating point)")
    radius_m: float = Field(200.0, ge=20.0, le=1e5, description="leader circle radius, m")
    lambda_interval: tuple[float, float] = Field((0.1, 5.5), description="eigenvalue interval of H the "
                                                 "FRFTC gain is certified on")
    topology: Literal["full", "line"] = Field("full", description="start topology (Figs. 5/6)")
    spacing_m: float = Field(10.0, ge=0.0, le=1e4, description="formation h_i = (s i, s i) north/east, m")
    h: list[tuple[float, float]] | None = Field(None, description="explicit formation offsets (north, east) "
                                                "per follower, m (overrides spacing_m)")
    setpoint_mode: Literal["reference", "estimate"] = Field(
        "reference", description="what the setpoint carries: the reference model integrated under u "
        "(default), or the follower's estimate with the acceleration of u")
    do_gain: float = Field(2.0, gt=0.0, le=1000.0, description="distributed observer gain c, 1/s")
    max_lateral_accel_mps2: float = Field(9.81, gt=0.0, le=100.0, description="acceleration feedforward "
                                          "across the velocity is clipped to this: g tan(45 deg), "
                                          "ArduPlane's default roll limit, m/s^2")
    max_forward_accel_mps2: float = Field(3.5, gt=0.0, le=100.0, description="... along the velocity: "
                                          "(45 N full thrust - 10 N cruise drag) / 10 kg, m/s^2")
    max_braking_accel_mps2: float = Field(1.0, gt=0.0, le=100.0, description="... against the velocity: "
                                          "10 N cruise drag at idle / 10 kg, m/s^2")
    accel_limits: bool = Field(True, description="clip the feedforward to the limits above (off: the "
                               "law's u unclipped, as the offline simulator)")
    max_reference_gap: tuple[float, float] | None = Field(
        (10.0, 10.0), description="anti-windup: each follower's reference model stays within (m, m/s) of "
        "its estimate; null = unbounded")
    max_extrapolation_s: float = Field(0.1, ge=0.0, le=1.0, description="a setpoint sent late is moved "
                                       "along its own motion by at most this, s")

    @field_validator("lambda_interval")
    @classmethod
    def _interval(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not (all(math.isfinite(x) for x in v) and 0.0 < v[0] < v[1]):
            raise ValueError(f"lambda_interval must satisfy 0 < lo < hi (finite), got {list(v)}")
        return v

    @field_validator("max_reference_gap")
    @classmethod
    def _gap(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not all(math.isfinite(x) and x > 0 for x in v):
            raise ValueError(f"max_reference_gap must be two positive finite numbers (m, m/s), got {list(v)}")
        return v

    def limits(self) -> AccelLimits | None:
        """The feedforward's envelope (None: unclipped)."""
        if not self.accel_limits:
            return None
        return AccelLimits(self.max_lateral_accel_mps2, self.max_forward_accel_mps2,
                           self.max_braking_accel_mps2)

    @field_validator("h")
    @classmethod
    def _h(cls, v: list[tuple[float, float]] | None) -> list[tuple[float, float]] | None:
        if v is not None and not all(math.isfinite(a) and math.isfinite(b) for a, b in v):
            raise ValueError("h: offsets must be finite")
        return v

    def offsets_ne_m(self, n_followers: int) -> list[tuple[float, float]]:
        """Formation offsets (north, east) of followers 1..N, m."""
        if self.h is not None:
            return list(self.h)
        return [(self.spacing_m * i, self.spacing_m * i) for i in range(1, n_followers + 1)]


class SecuritySection(BaseModel):
    """The Fig. 15 security schema (gcs/security): thresholds, windows, the rewiring rule."""

    model_config = _Strict
    enabled: bool = Field(True, description="run the schema (off: the graph changes only by scenario or "
                          "operator)")
    ace_window_s: float = Field(5.0, gt=0.0, le=600.0, description="sliding window of the live ACE, s")
    ace_threshold: float = Field(20.0, gt=0.0, description="ACE over the window above which the schema "
                                 "acts (isolate a dominating follower, else densify), m^2 s")
    dominance_share: float = Field(0.5, gt=0.0, lt=1.0, description="one follower's share of the summed "
                                   "ACE entries above which it is isolated")
    ace_holdoff_s: float = Field(10.0, ge=0.0, le=3600.0, description="no ACE decision this long after a "
                                 "change (the window must flush), s")
    ace_persist_s: float = Field(1.0, ge=0.0, le=600.0, description="the ACE must stay over the threshold "
                                 "this long before the rule acts, s")
    arm_after_s: float = Field(5.0, ge=0.0, le=3600.0, description="no ACE decision this long after the "
                               "formation starts (start transient), s")
    rejoin_after_s: float = Field(1.5, ge=0.0, le=3600.0, description="a lost vehicle's link must be up "
                                  "this long before its staged rejoin starts (not guid_timeout_s), s")
    guid_timeout_s: float = Field(3.0, gt=0.0, le=600.0, description="the vehicles' GUID_TIMEOUT: no "
                                  "setpoint this long and they loiter, s")
    resume_radius_m: float = Field(10.0, gt=0.0, le=1000.0, description="a follower back from a short loss, "
                                   "still in GUIDED and within this of its slot, resumes at once, m")
    rejoin_radius_m: float = Field(3.0, gt=0.0, le=1000.0, description="a rejoining follower joins the "
                                   "graph once within this of its slot, m")
    rejoin_settle_s: float = Field(1.0, ge=0.0, le=600.0, description="... for this long, s")
    rejoin_timeout_s: float = Field(120.0, gt=0.0, le=3600.0, description="a rejoining vehicle not near its "
                                    "slot after this long is not converging: isolated, s")
    fleet_silence_s: float = Field(0.1, gt=0.0, le=60.0, description="a link lost while every link was "
                                   "silent this long is a fleet stall (one common-mode outage), s")
    common_mode_max_s: float = Field(8.0, gt=0.0, le=3600.0, description="a common-mode outage longer "
                                     "than this falls back to per-link handling, s")
    mode_grace_s: float = Field(3.0, ge=0.0, le=600.0, description="after a mode command, another mode "
                                "is not a mode change for this long, s")
    handback_s: float = Field(20.0, ge=0.0, le=600.0, description="the followers' ramp from the virtual "
                              "leader back to a returned leader, s")
    rewire_rule: Literal["bridge", "nearest"] = Field("bridge", description="how the graph is rewired "
                                                      "around a removed follower")
    dense_topology: Literal["full", "line"] = Field("full", description="the denser graph to switch to")
    isolate_mode: Literal["LOITER", "RTL"] = Field("LOITER", description="failsafe mode commanded to an "
                                                   "isolated vehicle")
    event_log: str | None = Field("logs/events.jsonl", description="append every decision here (JSONL); "
                                  "null = no log")

    @model_validator(mode="after")
    def _timings(self) -> SecuritySection:
        if abs(self.rejoin_after_s - self.guid_timeout_s) < 0.5:
            raise ValueError(f"rejoin_after_s ({self.rejoin_after_s:g}) must differ from guid_timeout_s "
                             f"({self.guid_timeout_s:g}) by at least 0.5 s")
        if self.common_mode_max_s <= self.guid_timeout_s:
            raise ValueError(f"common_mode_max_s ({self.common_mode_max_s:g}) must exceed guid_timeout_s "
                             f"({self.guid_timeout_s:g})")
        return self


class BusSection(BaseModel):
    """Eclipse Zenoh (gcs.bus): state, ACE, topology, links and events out; commands in."""

    model_config = _Strict
    enabled: bool = Field(True, description="publish on Zenoh (off: the event log only)")
    mode: Literal["peer", "client"] = Field("peer", description="zenoh session mode")
    listen: list[str] | None = Field(None, description="zenoh listen endpoints; default "
                                     "tcp/127.0.0.1:7447, none when connect is given")
    connect: list[str] = Field(default_factory=list, description="zenoh endpoints to join (a gcs router)")
    state_hz: float = Field(10.0, gt=0.0, le=50.0, description="state/<sysid> rate, Hz")
    ace_hz: float = Field(1.0, gt=0.0, le=50.0, description="ace rate, Hz (and on every decision)")
    link_hz: float = Field(1.0, gt=0.0, le=50.0, description="link/<sysid> rate, Hz (and on change)")
    topology_period_s: float = Field(5.0, gt=0.0, le=3600.0,
                                     description="topology re-published this often (and on change), s")
    auth: bool = Field(True, description="require credentials on the command plane (gcs.bus.auth): "
                       "user/password, access control by role (watch, operate, drill), signed samples")
    credentials_dir: str | None = Field(None, description="where the credentials file lives (created "
                                        "on first start, mode 0600); default $XDG_CONFIG_HOME/frftc")
    operate_rate_per_s: float = Field(2.0, gt=0.0, le=1000.0,
                                      description="set_topology/isolate/rejoin commands per second")
    operate_burst: int = Field(10, ge=1, le=10_000, description="operate commands accepted at once")
    drill_rate_per_s: float = Field(1.0, gt=0.0, le=1000.0, description="drill commands per second")
    drill_burst: int = Field(5, ge=1, le=10_000, description="drill commands accepted at once")
    max_scheduled_drills: int = Field(16, ge=1, le=10_000,
                                      description="drill steps waiting for their time, at most")
    refused_summary_s: float = Field(5.0, gt=0.0, le=3600.0,
                                     description="refused commands: one summary event per this period, s")

    def command_limits(self) -> dict[str, tuple[float, int]]:
        """role -> (rate per s, burst) for gcs.bus.limits.CommandLimiter."""
        return {"operate": (self.operate_rate_per_s, self.operate_burst),
                "drill": (self.drill_rate_per_s, self.drill_burst)}

    def listen_endpoints(self) -> list[str]:
        if self.listen is not None:
            return list(self.listen)
        return [] if self.connect else ["tcp/127.0.0.1:7447"]


class StatusSection(BaseModel):
    model_config = _Strict
    interval_s: float = Field(5.0, gt=0.0, le=3600.0, description="status line period on stderr, s")


class ServeConfig(BaseModel):
    """The whole ``gcs serve`` configuration."""

    model_config = _Strict
    formation_id: str = Field("frftc", min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$",
                              description="names the formation (Zenoh keys formation/<id>/...)")
    link: LinkSection = Field(default_factory=lambda: LinkSection.model_validate({}))
    fleet: FleetSection = Field(default_factory=lambda: FleetSection.model_validate({}))
    control: ControlSection = Field(default_factory=lambda: ControlSection.model_validate({}))
    status: StatusSection = Field(default_factory=lambda: StatusSection.model_validate({}))
    security: SecuritySection = Field(default_factory=lambda: SecuritySection.model_validate({}))
    bus: BusSection = Field(default_factory=lambda: BusSection.model_validate({}))
    gate: GateSection = Field(default_factory=lambda: GateSection.model_validate({}))

    @model_validator(mode="after")
    def _consistent(self) -> ServeConfig:
        n = len(self.fleet.followers)
        if self.control.h is not None and len(self.control.h) != n:
            raise ValueError(f"control.h has {len(self.control.h)} offsets for {n} followers")
        floor = min(self.link.link_timeout_floor_s, self.link.link_timeout_s)
        if self.link.link_adaptive and floor <= self.security.fleet_silence_s:
            # a link lost before every link has been silent fleet_silence_s is an independent loss: with
            # a lower floor one stall of the fleet process reads as several independent losses
            raise ValueError(f"link.link_timeout_floor_s ({floor:g} s) must exceed security.fleet_silence_s "
                             f"({self.security.fleet_silence_s:g} s)")
        from gcs.bus.settings import BusConfigError, check_endpoints  # the network rule for zenoh

        for name, eps in (("bus.listen", self.bus.listen_endpoints()), ("bus.connect", self.bus.connect)):
            try:
                check_endpoints(eps, "zenoh", self.link.allow_remote)
            except BusConfigError as exc:
                raise ValueError(f"{name}: {exc}") from None
        return self


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else ("." if out else "") + str(part)
    return out or "(top level)"


def format_errors(exc: ValidationError, source: str) -> str:
    lines = []
    for err in exc.errors():
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        loc = tuple(err.get("loc", ()))
        lines.append(f"{source}: {_loc(loc)}: {msg}" if loc else f"{source}: {msg}")
    return "\n".join(lines)


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``, table by table; a None in ``over`` keeps ``base``'s value."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping):
            merged = _merge(dict(out.get(k) or {}), v)
            if merged or k in out:
                out[k] = merged
        elif v is not None:
            out[k] = v
    return out


def build_serve_config(raw: Mapping[str, Any], overrides: Mapping[str, Any] | None = None,
                       source: str = "config") -> ServeConfig:
    """Validate a raw table (from TOML) with nested command-line ``overrides`` (None = keep)."""
    data = _merge(dict(raw), overrides or {})
    try:
        return ServeConfig.model_validate(data)
    except ValidationError as exc:
        raise ServeConfigError(format_errors(exc, source)) from None


def load_serve_config(path: str | Path | None, overrides: Mapping[str, Any] | None = None) -> ServeConfig:
    """Read and validate a TOML file (None: defaults) with command-line overrides on top."""
    if path is None:
        return build_serve_config({}, overrides, source="options")
    p = Path(path)
    try:
        with p.open("rb") as f:
            raw = tomllib.load(f)
    except OSError as exc:
        raise ServeConfigError(f"{p}: cannot read config file: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ServeConfigError(f"{p}: not valid TOML: {exc}") from None
    return build_serve_config(raw, overrides, source=str(p))
