"""Pydantic models of every Zenoh payload: versioned JSON that a third party decodes without ``gcs``.

Every payload is a JSON object whose ``schema`` field names it and its version (``"frftc.state/1"``);
a change that breaks a reader bumps the version. Models forbid unknown fields, are frozen and refuse
NaN/inf (JSON has neither): build them with finite numbers, ``None`` where a value is unknown.

Telemetry (published by the ground station, see :mod:`protocol.keys` for the keys):
:class:`StateMsg`, :class:`AceMsg`, :class:`TopologyMsg`, :class:`LinkMsg`, :class:`EventMsg`,
:class:`ConfigMsg`. Commands (queries on ``cmd/<verb>``) and their :class:`CommandReply` live in
:mod:`protocol.commands` and are re-exported here.

Decode any payload with :func:`decode` (dispatch on ``schema``) or ``Model.from_json``; both raise
:class:`PayloadError` (a ``ValueError``) with one line naming the field.

Units: ``t_s`` is the service's clock (s since it started), ``unix_time_s`` wall-clock (s since
1970), positions in m and velocities in m/s in the local NED frame; the paper's ``x`` is north and
``z`` is east (:mod:`protocol.ardupilot`).
"""

from __future__ import annotations

from typing import Any, ClassVar, Final, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from protocol import keys
from protocol.commands import (
    CMD_SCHEMA,
    DRILL_KINDS,
    FAULT_TYPES,
    REPLY_SCHEMA,
    ClearDrill,
    Command,
    CommandError,
    CommandReply,
    DrillCmd,
    FaultDrill,
    IsolateCmd,
    LinkLossDrill,
    RejoinCmd,
    SetTopologyCmd,
    decode_command,
)
from protocol.payload import (
    MAX_EDGES,
    MAX_PAYLOAD_BYTES,
    Edge,
    JsonScalar,
    Payload,
    PayloadError,
    Sysid,
    Vec2,
    Vec3,
    check_schema,
    format_validation_error,
    load_json_object,
    short_repr,
)

STATE_SCHEMA: Final = "frftc.state/1"
ACE_SCHEMA: Final = "frftc.ace/1"
TOPOLOGY_SCHEMA: Final = "frftc.topology/1"
LINK_SCHEMA: Final = "frftc.link/1"
EVENT_SCHEMA: Final = "frftc.event/1"
CONFIG_SCHEMA: Final = "frftc.config/1"

#: Event kinds of the security schema (Fig. 15 decisions).
SECURITY_EVENT_KINDS: frozenset[str] = frozenset({
    "link_lost", "rejoin", "isolate", "densify", "set_topology", "operator_isolate", "operator_rejoin",
    "leader_lost", "leader_restored", "rewire", "resynthesis_started", "gain_updated", "gain_failed",
    "common_mode_outage", "mode_change", "link_restored", "rejoin_complete",
})
#: Service-level event kinds (life cycle, drills, commands, vehicles, the bus itself).
SERVICE_EVENT_KINDS: frozenset[str] = frozenset({
    "service_started", "service_stopped", "vehicle_acquired", "vehicle_lost", "drill_started",
    "drill_ended", "command_applied", "command_rejected", "bus_connected", "bus_disconnected",
    "bus_reconnected",
}) | frozenset({
    # the ground station's own hardening (gcs/links: gate, pinning, forwarding port; host faults)
    "implausible_telemetry", "duplicate_sysid", "address_moved", "tool_command", "storage_error",
    "vehicle_error",
})
EVENT_KINDS: frozenset[str] = SECURITY_EVENT_KINDS | SERVICE_EVENT_KINDS


class TopologySnapshot(BaseModel):
    """A graph as sysids: undirected follower ``edges``, leader-``pinned`` followers, and the vehicles
    taken out of it (``isolated`` by the fault rule or an operator, ``lost`` by link loss)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    name: str = Field(max_length=64)
    edges: list[Edge] = Field(default_factory=list, max_length=MAX_EDGES)
    pinned: list[Sysid] = Field(default_factory=list, max_length=254)
    isolated: list[Sysid] = Field(default_factory=list, max_length=254)
    lost: list[Sysid] = Field(default_factory=list, max_length=254)

    @field_validator("edges")
    @classmethod
    def _no_self_loops(cls, edges: list[tuple[int, int]]) -> list[tuple[int, int]]:
        for a, b in edges:
            if a == b:
                raise ValueError(f"edge ({a}, {b}) joins a vehicle to itself")
        return edges


class StateMsg(Payload):
    """One vehicle at 10 Hz (key ``state/<sysid>``)."""

    SCHEMA: ClassVar[str] = STATE_SCHEMA
    schema_: Literal["frftc.state/1"] = Field(default=STATE_SCHEMA, alias="schema")
    formation_id: str
    sysid: Sysid
    role: Literal["leader", "follower"]
    t_s: float = Field(description="service time, s")
    unix_time_s: float = Field(ge=0, description="wall clock, s since 1970")
    mode: str = Field(min_length=1, max_length=32, description="ArduPlane mode name, e.g. GUIDED")
    armed: bool
    status: Literal["ACTIVE", "LOST", "ISOLATED", "REJOINING", "PARKED"]
    link_up: bool
    link_age_s: float | None = Field(ge=0, description="s since the last valid message; None: never heard")
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    slot_ned_m: Vec2 = Field(description="where the formation wants the vehicle (north, east), m")
    error_m: Vec2 = Field(description="formation error (paper x = north, z = east), m")

    @field_validator("formation_id")
    @classmethod
    def _fid(cls, v: str) -> str:
        return keys.validate_formation_id(v)

    @field_validator("status", mode="before")
    @classmethod
    def _upper(cls, v: object) -> object:
        return v.upper() if isinstance(v, str) else v


class AceMsg(Payload):
    """The sliding-window accumulated cooperative error, eq. (39) (key ``ace``, 1 Hz and on change).

    ``ace`` is the mean of the x/z entries (m^2 s); ``entries`` maps each sysid to its ``[x, z]``
    squared-L2 entries over the last ``window_s`` s."""

    SCHEMA: ClassVar[str] = ACE_SCHEMA
    schema_: Literal["frftc.ace/1"] = Field(default=ACE_SCHEMA, alias="schema")
    t_s: float
    window_s: float = Field(gt=0)
    ace: float = Field(ge=0, description="m^2 s")
    threshold: float = Field(ge=0, description="ace_threshold, m^2 s")
    entries: dict[Sysid, Vec2] = Field(default_factory=dict, max_length=254)


class TopologyMsg(Payload):
    """The applied communication topology (key ``topology``): follower k (0-based) is
    ``follower_sysids[k]``; ``eigenvalues`` of H = L + Delta over the active followers, ascending;
    ``covered``: all inside ``certified_interval`` of the installed gain; ``gamma`` its H-inf bound."""

    SCHEMA: ClassVar[str] = TOPOLOGY_SCHEMA
    schema_: Literal["frftc.topology/1"] = Field(default=TOPOLOGY_SCHEMA, alias="schema")
    t_s: float
    epoch: int = Field(ge=0, description="increments with every change of the applied graph")
    name: str = Field(max_length=64)
    n_followers: int = Field(ge=0, le=253)
    follower_sysids: list[Sysid] = Field(max_length=253)
    edges: list[Edge] = Field(max_length=MAX_EDGES)
    pinned: list[Sysid] = Field(max_length=253)
    isolated: list[Sysid] = Field(default_factory=list, max_length=253)
    lost: list[Sysid] = Field(default_factory=list, max_length=253)
    eigenvalues: list[float] = Field(max_length=253)
    certified_interval: Vec2
    covered: bool
    gamma: float | None = Field(default=None, ge=0)

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if len(self.follower_sysids) != self.n_followers:
            raise ValueError(
                f"follower_sysids has {len(self.follower_sysids)} entries, n_followers is {self.n_followers}"
            )
        lo, hi = self.certified_interval
        if lo > hi:
            raise ValueError(f"certified_interval [{lo}, {hi}] has lo > hi")
        return self


class LinkMsg(Payload):
    """One vehicle's MAVLink link (key ``link/<sysid>``, 1 Hz and on change)."""

    SCHEMA: ClassVar[str] = LINK_SCHEMA
    schema_: Literal["frftc.link/1"] = Field(default=LINK_SCHEMA, alias="schema")
    sysid: Sysid
    up: bool
    age_s: float | None = Field(ge=0, description="s since the last valid message; None: never heard")
    rate_hz: float = Field(ge=0, description="valid messages per second")
    loss_fraction: float = Field(ge=0, le=1, description="from MAVLink sequence gaps")
    address: str | None = Field(default=None, max_length=128, description="the vehicle's host:port")


class EventMsg(Payload):
    """A security decision or a service-level event (key ``event``; also one line of the JSONL log).

    ``kind`` is one of :data:`EVENT_KINDS`. Decisions carry the graph ``before``/``after`` (sysids),
    the ``eigenvalues`` of H after, whether the gain still ``covered`` them, the certified
    ``interval`` and the ``ace`` that triggered it; ``actions`` lists what the service did."""

    SCHEMA: ClassVar[str] = EVENT_SCHEMA
    schema_: Literal["frftc.event/1"] = Field(default=EVENT_SCHEMA, alias="schema")
    t_s: float
    unix_time_s: float = Field(ge=0)
    kind: str
    reason: str = Field(max_length=2000)
    sysid: Sysid | None = None
    epoch: int = Field(ge=0)
    before: TopologySnapshot | None = None
    after: TopologySnapshot | None = None
    eigenvalues: list[float] = Field(default_factory=list, max_length=253)
    covered: bool | None = None
    interval: Vec2 | None = None
    ace: float | None = Field(default=None, ge=0)
    actions: list[dict[str, JsonScalar]] = Field(default_factory=list, max_length=64)
    detail: dict[str, Any] = Field(default_factory=dict, max_length=64)

    @field_validator("kind")
    @classmethod
    def _known_kind(cls, v: str) -> str:
        if v not in EVENT_KINDS:
            raise ValueError(f"unknown event kind {v!r}; expected one of {', '.join(sorted(EVENT_KINDS))}")
        return v


class ConfigMsg(Payload):
    """The service configuration (queryable ``config``): a free-form JSON object in an envelope."""

    SCHEMA: ClassVar[str] = CONFIG_SCHEMA
    schema_: Literal["frftc.config/1"] = Field(default=CONFIG_SCHEMA, alias="schema")
    config: dict[str, Any]


TELEMETRY_MODELS: tuple[type[Payload], ...] = (StateMsg, AceMsg, TopologyMsg, LinkMsg, EventMsg, ConfigMsg)
_DECODABLE: tuple[type[Payload], ...] = (*TELEMETRY_MODELS, CommandReply)
MODELS_BY_SCHEMA: dict[str, type[Payload]] = {m.SCHEMA: m for m in _DECODABLE}


def decode(payload: bytes | bytearray | str) -> Payload:
    """Decode any telemetry payload or a :class:`CommandReply`, dispatching on its ``schema``."""
    obj = load_json_object(payload)
    schema = obj.get("schema")
    if schema == CMD_SCHEMA:
        return decode_command(payload)
    model = MODELS_BY_SCHEMA.get(schema) if isinstance(schema, str) else None
    if model is None:
        known = ", ".join(sorted([*MODELS_BY_SCHEMA, CMD_SCHEMA]))
        raise PayloadError(f"schema: unknown {short_repr(schema)} (expected one of {known})")
    return model.from_json(payload)


__all__ = [
    "ACE_SCHEMA",
    "CMD_SCHEMA",
    "CONFIG_SCHEMA",
    "DRILL_KINDS",
    "EVENT_KINDS",
    "EVENT_SCHEMA",
    "FAULT_TYPES",
    "LINK_SCHEMA",
    "MAX_PAYLOAD_BYTES",
    "MODELS_BY_SCHEMA",
    "REPLY_SCHEMA",
    "SECURITY_EVENT_KINDS",
    "SERVICE_EVENT_KINDS",
    "STATE_SCHEMA",
    "TELEMETRY_MODELS",
    "TOPOLOGY_SCHEMA",
    "AceMsg",
    "ClearDrill",
    "Command",
    "CommandError",
    "CommandReply",
    "ConfigMsg",
    "DrillCmd",
    "EventMsg",
    "FaultDrill",
    "IsolateCmd",
    "LinkLossDrill",
    "LinkMsg",
    "Payload",
    "PayloadError",
    "RejoinCmd",
    "SetTopologyCmd",
    "StateMsg",
    "TopologyMsg",
    "TopologySnapshot",
    "check_schema",
    "decode",
    "decode_command",
    "format_validation_error",
    "load_json_object",
]
