"""Commands to the ground station (Zenoh queries on ``formation/<id>/cmd/<verb>``) and their reply.

A command is one JSON object ``{"schema": "frftc.cmd/1", "cmd": <verb>, ...}``, a discriminated union
on ``cmd``; the verb is also the last chunk of the query's key. :func:`decode_command` turns a payload
into a model or raises :class:`CommandError` with one line naming the field. Commands validate
strictly (no ``"4"`` for 4, no ``true`` for 1, no unknown field). Whether a sysid belongs to THIS
formation is the service's check, not the contract's: here a sysid only has to lie in 1..254.

Every query is answered with a :class:`CommandReply` (``ok``, the ``cmd``, an ``error`` or a
``detail``).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Final, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from protocol.payload import (
    MAX_EDGES,
    Edge,
    Payload,
    PayloadError,
    Sysid,
    check_schema,
    format_validation_error,
    load_json_object,
    short_repr,
)

CMD_SCHEMA: Final = "frftc.cmd/1"
REPLY_SCHEMA: Final = "frftc.reply/1"

#: Drill kinds (``drill.kind``) and fault types (``drill.type``, Tables 1/2 of the paper).
DRILL_KINDS: tuple[str, ...] = ("link_loss", "fault", "clear")
FAULT_TYPES: tuple[str, ...] = ("constant", "sincos", "saturation", "failure")

#: Longest drill delay and duration, s.
MAX_DELAY_S = 3600.0
MAX_DURATION_S = 600.0

_STRICT = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False, populate_by_name=True)


class CommandError(PayloadError):
    """A command payload that cannot be executed as sent (bad JSON, schema, verb, type or range)."""


class _Command(Payload):
    model_config = _STRICT
    SCHEMA: ClassVar[str] = CMD_SCHEMA
    schema_: Literal["frftc.cmd/1"] = Field(default=CMD_SCHEMA, alias="schema")

    def to_json(self) -> bytes:
        """Compact JSON without the optional fields left unset (``null`` is accepted on input)."""
        return self.model_dump_json(by_alias=True, exclude_none=True).encode()


class SetTopologyCmd(_Command):
    """Apply a configured ``preset`` ("full" or "line"), or an explicit graph: undirected ``edges``
    between follower sysids and the ``pinned`` followers that hear the leader (both given)."""

    cmd: Literal["set_topology"] = "set_topology"
    preset: Literal["full", "line"] | None = None
    edges: list[Edge] | None = Field(default=None, max_length=MAX_EDGES)
    pinned: list[Sysid] | None = Field(default=None, max_length=253)
    name: str | None = Field(default=None, min_length=1, max_length=64)

    @model_validator(mode="after")
    def _one_form(self) -> Self:
        explicit = self.edges is not None or self.pinned is not None
        if self.preset is not None and explicit:
            raise ValueError("give either preset or edges+pinned, not both")
        if self.preset is None:
            if self.edges is None or self.pinned is None:
                raise ValueError("give a preset ('full' or 'line') or both edges and pinned")
            if not self.pinned:
                raise ValueError("pinned: at least one follower must hear the leader")
            if len(set(self.pinned)) != len(self.pinned):
                raise ValueError(f"pinned: duplicate sysids in {self.pinned}")
            seen: set[frozenset[int]] = set()
            for a, b in self.edges:
                if a == b:
                    raise ValueError(f"edges: ({a}, {b}) joins a vehicle to itself")
                if frozenset((a, b)) in seen:
                    raise ValueError(f"edges: ({a}, {b}) is given twice")
                seen.add(frozenset((a, b)))
        elif self.name is not None:
            raise ValueError("name: only for an explicit graph (the preset is its own name)")
        return self


class IsolateCmd(_Command):
    """Take follower ``sysid`` out of the graph and command its failsafe mode."""

    cmd: Literal["isolate"] = "isolate"
    sysid: Sysid


class RejoinCmd(_Command):
    """Bring an isolated (or lost and back) vehicle ``sysid`` into the graph again."""

    cmd: Literal["rejoin"] = "rejoin"
    sysid: Sysid


class LinkLossDrill(BaseModel):
    """Vehicle ``sysid`` goes silent ``at_s`` s from now for ``duration_s`` s, then comes back by itself."""

    model_config = _STRICT
    kind: Literal["link_loss"] = "link_loss"
    sysid: Sysid
    at_s: float = Field(default=0.0, ge=0, le=MAX_DELAY_S, description="delay from now, s")
    duration_s: float = Field(gt=0, le=MAX_DURATION_S, description="s")


class FaultDrill(BaseModel):
    """An actuator fault on vehicle ``sysid`` from ``at_s`` s from now, for ``duration_s`` s (None:
    until a ``clear`` drill). ``type``: ``constant`` (needs ``mu_p``, ``mu_b``), ``sincos``
    (``mu_P = mu_p sin^2(pi t / period_s)``, ``mu_beta = mu_b cos^2(...)``: needs ``mu_p``, ``mu_b``,
    ``period_s``), ``saturation`` (optional bounds ``p_max_n``, ``beta_max_rad``; the vehicle's
    SIM_SAT_* defaults 45 N, 1 rad otherwise), ``failure`` (mu = 1: no rates)."""

    model_config = _STRICT
    kind: Literal["fault"] = "fault"
    sysid: Sysid
    type: Literal["constant", "sincos", "saturation", "failure"]
    mu_p: float | None = Field(default=None, ge=0, le=1, description="thrust fault rate")
    mu_b: float | None = Field(default=None, ge=0, le=1, description="sideslip fault rate")
    period_s: float | None = Field(default=None, gt=0, le=MAX_DELAY_S, description="T of sin^2(pi t / T)")
    p_max_n: float | None = Field(default=None, ge=0.1, le=1000, description="thrust bound, N")
    beta_max_rad: float | None = Field(default=None, ge=0.01, le=1.5, description="sideslip bound, rad")
    at_s: float = Field(default=0.0, ge=0, le=MAX_DELAY_S, description="delay from now, s")
    duration_s: float | None = Field(
        default=None, gt=0, le=MAX_DURATION_S, description="s; None: until a clear drill"
    )

    @model_validator(mode="after")
    def _fields_of_type(self) -> Self:
        needs = {
            "constant": ("mu_p", "mu_b"),
            "sincos": ("mu_p", "mu_b", "period_s"),
            "saturation": (),
            "failure": (),
        }[self.type]
        allowed = set(needs) | ({"p_max_n", "beta_max_rad"} if self.type == "saturation" else set())
        for name in ("mu_p", "mu_b", "period_s", "p_max_n", "beta_max_rad"):
            given = getattr(self, name) is not None
            if name in needs and not given:
                raise ValueError(f"{name} is required for type {self.type!r}")
            if given and name not in allowed:
                raise ValueError(f"{name} does not apply to type {self.type!r}")
        return self


class ClearDrill(BaseModel):
    """End every drill on vehicle ``sysid``: restore its link and clear its faults."""

    model_config = _STRICT
    kind: Literal["clear"] = "clear"
    sysid: Sysid


Drill = Annotated[LinkLossDrill | FaultDrill | ClearDrill, Field(discriminator="kind")]


class DrillCmd(_Command):
    """A drill: ``drill`` is one of :class:`LinkLossDrill`, :class:`FaultDrill`, :class:`ClearDrill`;
    ``force`` to drill the leader."""

    _TAGS: ClassVar[frozenset[str]] = frozenset(DRILL_KINDS)
    cmd: Literal["drill"] = "drill"
    drill: Drill
    #: A drill on the leader takes the whole formation with it: refused unless forced (None: not).
    force: bool | None = None


Command = SetTopologyCmd | IsolateCmd | RejoinCmd | DrillCmd
COMMAND_MODELS: dict[str, type[_Command]] = {
    "set_topology": SetTopologyCmd,
    "isolate": IsolateCmd,
    "rejoin": RejoinCmd,
    "drill": DrillCmd,
}


def decode_command(payload: bytes | bytearray | str) -> Command:
    """Decode a command payload; :class:`CommandError` (one line, naming the field) otherwise.

    Checked in order: UTF-8 JSON object, ``schema`` (name and version), ``cmd`` (a known verb), then
    the fields of that command (types strictly, ranges, unknown fields)."""
    try:
        obj = load_json_object(payload)
        check_schema(obj, CMD_SCHEMA)
    except CommandError:
        raise
    except PayloadError as exc:
        raise CommandError(str(exc)) from None
    verb = obj.get("cmd")
    verbs = ", ".join(COMMAND_MODELS)
    if "cmd" not in obj:
        raise CommandError(f"cmd: missing (expected one of {verbs})")
    model = COMMAND_MODELS.get(verb) if isinstance(verb, str) else None
    if model is None:
        raise CommandError(f"cmd: unknown command {short_repr(verb)} (expected one of {verbs})")
    raw = payload if isinstance(payload, str) else bytes(payload)
    try:
        cmd = model.model_validate_json(raw)
    except ValidationError as exc:
        raise CommandError(format_validation_error(exc, model._TAGS)) from None
    assert isinstance(cmd, SetTopologyCmd | IsolateCmd | RejoinCmd | DrillCmd)
    return cmd


class CommandReply(Payload):
    """The answer to every command query: ``ok`` with an optional ``detail``, or an ``error`` message."""

    SCHEMA: ClassVar[str] = REPLY_SCHEMA
    schema_: Literal["frftc.reply/1"] = Field(default=REPLY_SCHEMA, alias="schema")
    ok: bool
    cmd: str | None = Field(default=None, max_length=32)
    error: str | None = Field(default=None, max_length=2000)
    detail: dict[str, Any] = Field(default_factory=dict)
    #: The service's MAC over this reply (without this field) and the nonce the query carried as its
    #: attachment (hex); None from a service without credentials. See gcs.bus.auth.
    service_mac: str | None = Field(default=None, max_length=64, pattern=r"^[0-9a-f]*$")

    def to_json(self) -> bytes:
        """The wire form; ``service_mac`` only when there is one (the MAC covers the rest)."""
        exclude = {"service_mac"} if self.service_mac is None else None
        return self.model_dump_json(by_alias=True, exclude=exclude).encode()

    @model_validator(mode="after")
    def _ok_xor_error(self) -> Self:
        if self.ok and self.error is not None:
            raise ValueError("error: must be empty when ok is true")
        if not self.ok and not self.error:
            raise ValueError("error: required when ok is false")
        return self

    @classmethod
    def success(cls, cmd: str | None, **detail: Any) -> CommandReply:
        return cls(ok=True, cmd=cmd, detail=detail)

    @classmethod
    def failure(cls, cmd: str | None, error: str, **detail: Any) -> CommandReply:
        return cls(ok=False, cmd=cmd, error=error[:2000], detail=detail)
