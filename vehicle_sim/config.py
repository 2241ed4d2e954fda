"""Fleet file (TOML) model for ``vehicle-sim``: parsed once, at the edge, into frozen pydantic models.

Every table rejects unknown keys (``extra="forbid"``) so a typo is an error that names the field,
not a silently ignored setting. See ``vehicle_sim/fleet_example.toml`` for a commented example.

Addresses follow the project's network rule: binds and ``outs`` must be loopback
(127.0.0.0/8 or ``localhost``) unless ``allow_remote = true``.
"""

from __future__ import annotations

import ipaddress
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from protocol import mavlink as mav
from protocol.net import is_loopback_host, parse_host_port
from vehicle_sim.model.params import ParamError, ParamStore

__all__ = [
    "ConfigError",
    "FaultInjection",
    "FleetConfig",
    "FormationConfig",
    "HomeConfig",
    "TelemetryRates",
    "VehicleOverride",
    "format_validation_error",
    "load_fleet_file",
    "parse_host_port",
]


class ConfigError(ValueError):
    """A fleet file or argument that cannot be used; the message names the field."""


_Strict = ConfigDict(extra="forbid", frozen=True)


def _check_params(params: Mapping[str, float]) -> dict[str, float]:
    """Validate names and ranges against the vehicle's parameter table; canonical upper-case names."""
    store = ParamStore()
    out: dict[str, float] = {}
    for name, value in params.items():
        try:
            spec = store.spec(name)
            out[spec.name] = store.set(spec.name, value)
        except ParamError as exc:
            raise ValueError(str(exc)) from exc
        if spec.name == mav.SYSID_THISMAV:
            raise ValueError(f"{mav.SYSID_THISMAV} is set from the vehicle's position in the fleet")
    return out


class HomeConfig(BaseModel):
    """Origin of every vehicle's local NED frame (GLOBAL_POSITION_INT, DO_REPOSITION)."""

    model_config = _Strict
    lat_deg: float = Field(mav.DEFAULT_HOME.lat_deg, gt=-90.0, lt=90.0)
    lon_deg: float = Field(mav.DEFAULT_HOME.lon_deg, ge=-180.0, le=180.0)
    alt_m: float = Field(mav.DEFAULT_HOME.alt_m, ge=-500.0, le=10000.0, description="AMSL, m")

    def to_home(self) -> mav.Home:
        return mav.Home(self.lat_deg, self.lon_deg, self.alt_m)


class FormationConfig(BaseModel):
    """Start-up preset: the paper's line formation behind the leader at the operating point
    (:func:`vehicle_sim.model.vehicle.line_formation`: follower i at h_i = (spacing i, spacing i) north/east
    of the leader, every vehicle at 10*pi m/s on ``heading_deg``; 225 = away from the followers)."""

    model_config = _Strict
    spacing_m: float = Field(10.0, gt=0.0, le=10000.0,
                             description="offset step per follower along north and along east, m")
    heading_deg: float = Field(225.0, ge=0.0, lt=360.0,
                               description="common start heading, deg clockwise from north (NED)")
    mode: str = Field("GUIDED", description="initial flight mode (ArduPlane name)")
    armed: bool = True
    offsets_ne_m: list[tuple[float, float]] | None = Field(
        None, description="start offsets of followers 1..count-1 from the leader, (north, east) m; "
                          "replaces the spacing preset (e.g. a scenario's h_i plus its initial error)")

    @field_validator("offsets_ne_m")
    @classmethod
    def _offsets_finite(cls, v: list[tuple[float, float]] | None) -> list[tuple[float, float]] | None:
        for i, (n, e) in enumerate(v or ()):
            if not (math.isfinite(n) and math.isfinite(e) and abs(n) <= 1.0e5 and abs(e) <= 1.0e5):
                raise ValueError(f"offsets_ne_m[{i}] = ({n}, {e}) must be finite and within 100 km")
        return v

    @field_validator("mode")
    @classmethod
    def _mode_known(cls, v: str) -> str:
        m = mav.mode_from_name(v)
        if m not in mav.SUPPORTED_MODES:
            raise ValueError(f"mode {v!r} is not supported; use one of "
                             f"{', '.join(sorted(x.name for x in mav.SUPPORTED_MODES))}")
        return m.name


class TelemetryRates(BaseModel):
    """Default stream rates in Hz (0 = off); a GCS changes them per link with SET_MESSAGE_INTERVAL."""

    model_config = _Strict
    heartbeat_hz: float = Field(1.0, ge=0.0, le=1000.0)
    local_position_hz: float = Field(50.0, ge=0.0, le=1000.0)
    global_position_hz: float = Field(50.0, ge=0.0, le=1000.0)
    attitude_hz: float = Field(50.0, ge=0.0, le=1000.0)
    vfr_hud_hz: float = Field(50.0, ge=0.0, le=1000.0)
    sys_status_hz: float = Field(1.0, ge=0.0, le=1000.0)
    system_time_hz: float = Field(1.0, ge=0.0, le=1000.0)
    position_target_hz: float = Field(10.0, ge=0.0, le=1000.0)
    named_value_hz: float = Field(0.0, ge=0.0, le=1000.0, description="NAMED_VALUE_FLOAT THRUST/BETA...")
    gps_raw_hz: float = Field(2.0, ge=0.0, le=1000.0,
                              description="GPS_RAW_INT (3D fix, 10 satellites; MAVSDK gps_info/raw_gps)")
    extended_sys_state_hz: float = Field(1.0, ge=0.0, le=1000.0,
                                         description="EXTENDED_SYS_STATE (landed_state: MAVSDK in_air)")
    param_burst: int = Field(5, ge=1, le=100, description="PARAM_VALUEs sent per physics step on a list")
    coalesce: bool = Field(True, description="the stream frames due at one physics step go to a destination "
                           "in one datagram (as ArduPilot's UDP links do); false: one frame per datagram")


class VehicleOverride(BaseModel):
    """Per-vehicle parameter overrides (applied over the fleet-wide ``params``)."""

    model_config = _Strict
    sysid: int = Field(ge=1, le=254)
    params: dict[str, float] = Field(default_factory=dict)

    @field_validator("params")
    @classmethod
    def _params_valid(cls, v: dict[str, float]) -> dict[str, float]:
        return _check_params(v)


class FaultInjection(BaseModel):
    """At ``at_s`` (fleet time, s) set parameter ``param`` of ``sysid`` (0 = every vehicle) to ``value``;
    with ``restore_at_s`` put the value it had just before back at that time."""

    model_config = _Strict
    at_s: float = Field(ge=0.0)
    sysid: int = Field(0, ge=0, le=254)
    param: str
    value: float
    restore_at_s: float | None = Field(None, ge=0.0)

    @model_validator(mode="after")
    def _valid(self) -> FaultInjection:
        _check_params({self.param: self.value})
        if self.restore_at_s is not None and self.restore_at_s <= self.at_s:
            raise ValueError(f"restore_at_s ({self.restore_at_s}) must be after at_s ({self.at_s})")
        return self

    @property
    def param_name(self) -> str:
        return ParamStore().spec(self.param).name


class FleetConfig(BaseModel):
    """The whole fleet: one process, one UDP port per vehicle (sysid i on base_port + i - 1)."""

    model_config = _Strict
    count: int = Field(1, ge=1, le=254, description="vehicles, sysid 1..count")
    base_port: int = Field(14561, ge=0, le=65535, description="port of sysid 1; 0 = ephemeral ports")
    allow_remote: bool = Field(False, description="allow non-loopback bind/outs (network rule)")
    bind: str = Field("127.0.0.1", description="address the vehicle ports bind")
    outs: list[str] = Field(default_factory=lambda: ["127.0.0.1:14550"], max_length=16,
                            description="HOST:PORT every vehicle streams to")
    physics_hz: float = Field(100.0, ge=1.0, le=1000.0)
    duration_s: float | None = Field(None, gt=0.0, description="stop after this long (None: until a signal)")
    fleet_id: str = Field("frftc", min_length=1, max_length=64, description="seeds AUTOPILOT_VERSION uids")
    signing_key: str | None = Field(None, description="key file (raw 32 bytes, 64 hex chars or passphrase)")
    signing_strict: bool = Field(False, description="reject every unsigned frame, not only commands")
    control_port: int | None = Field(None, ge=0, le=65535, description="loopback text control port (0: any)")
    peer_timeout_s: float = Field(30.0, gt=0.0, le=3600.0, description="forget a silent peer after this long")
    max_peers: int = Field(8, ge=1, le=64)
    home: HomeConfig = Field(default_factory=lambda: HomeConfig.model_validate({}))
    formation: FormationConfig = Field(default_factory=lambda: FormationConfig.model_validate({}))
    telemetry: TelemetryRates = Field(default_factory=lambda: TelemetryRates.model_validate({}))
    params: dict[str, float] = Field(default_factory=dict, description="fleet-wide parameter overrides")
    vehicles: list[VehicleOverride] = Field(default_factory=list)
    faults: list[FaultInjection] = Field(default_factory=list)

    @field_validator("outs")
    @classmethod
    def _outs_parse(cls, v: list[str], info: ValidationInfo) -> list[str]:
        remote_ok = bool(info.data.get("allow_remote", False))
        for i, text in enumerate(v):
            try:
                host, _ = parse_host_port(text)
            except ValueError as exc:
                raise ValueError(f"[{i}] {exc}") from exc
            if not remote_ok and not is_loopback_host(host):
                raise ValueError(f"[{i}] {text!r} is not loopback; pass --allow-remote "
                                 "(allow_remote = true) to stream to other hosts")
        return v

    @field_validator("bind")
    @classmethod
    def _bind_ip(cls, v: str, info: ValidationInfo) -> str:
        host = "127.0.0.1" if v == "localhost" else v
        try:
            addr = ipaddress.ip_address(host)
        except ValueError as exc:
            raise ValueError(f"{v!r} must be an IPv4 address or 'localhost'") from exc
        if addr.version != 4:
            raise ValueError(f"{v!r}: only IPv4 is supported")
        if not info.data.get("allow_remote", False) and not addr.is_loopback:
            raise ValueError(f"{v!r} is not loopback; pass --allow-remote (allow_remote = true) "
                             "to serve other hosts")
        return host

    @field_validator("params")
    @classmethod
    def _params_valid(cls, v: dict[str, float]) -> dict[str, float]:
        return _check_params(v)

    @model_validator(mode="after")
    def _consistent(self) -> FleetConfig:
        if self.base_port and self.base_port + self.count - 1 > 65535:
            raise ValueError(f"base_port {self.base_port} + count {self.count} exceeds port 65535")
        seen: set[int] = set()
        for i, v in enumerate(self.vehicles):
            if v.sysid > self.count:
                raise ValueError(f"vehicles[{i}].sysid {v.sysid} > count {self.count}")
            if v.sysid in seen:
                raise ValueError(f"vehicles[{i}].sysid {v.sysid} appears twice")
            seen.add(v.sysid)
        offs = self.formation.offsets_ne_m
        if offs is not None and len(offs) != self.count - 1:
            raise ValueError(f"formation.offsets_ne_m has {len(offs)} entries; count {self.count} needs "
                             f"{self.count - 1} (one per follower)")
        for i, f in enumerate(self.faults):
            if f.sysid > self.count:
                raise ValueError(f"faults[{i}].sysid {f.sysid} > count {self.count}")
        return self

    # ------------------------------------------------------------------ plain values for the core

    def out_addresses(self) -> list[tuple[str, int]]:
        return [parse_host_port(t) for t in self.outs]

    def params_for(self, sysid: int) -> dict[str, float]:
        """Fleet-wide overrides, then the vehicle's own."""
        merged = dict(self.params)
        for v in self.vehicles:
            if v.sysid == sysid:
                merged.update(v.params)
        return merged

    def signing_key_path(self, base_dir: Path | None = None) -> Path | None:
        if self.signing_key is None:
            return None
        p = Path(self.signing_key).expanduser()
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        return p


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def format_validation_error(exc: ValidationError, source: str = "") -> str:
    """One line per problem: ``source: field.path: message``."""
    lines = []
    for err in exc.errors():
        msg = err.get("msg", "invalid")
        msg = msg.removeprefix("Value error, ")
        where = _loc(tuple(err.get("loc", ())))
        prefix = "".join(f"{p}: " for p in (source, where) if p)
        lines.append(f"{prefix}{msg}")
    return "\n".join(lines)


def read_fleet_file(path: str | Path) -> dict[str, Any]:
    """Raw TOML table of a fleet file; ConfigError names the file and the TOML problem."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read fleet file: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from exc


def build_config(raw: Mapping[str, Any], overrides: Mapping[str, Any] | None = None,
                 source: str = "") -> FleetConfig:
    """Validate a raw table (from TOML) with command-line ``overrides`` on top; ConfigError on failure."""
    data = dict(raw)
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    try:
        return FleetConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from exc


def load_fleet_file(path: str | Path, overrides: Mapping[str, Any] | None = None) -> FleetConfig:
    return build_config(read_fleet_file(path), overrides, source=str(path))
