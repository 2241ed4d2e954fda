"""The base of every Zenoh payload model (:mod:`protocol.messages`, :mod:`protocol.commands`).

Frozen pydantic models that refuse unknown fields and non-finite numbers, serialize to compact JSON
with a ``schema`` field, and decode with one-line errors naming the field (:class:`PayloadError`).
"""

from __future__ import annotations

import json
from typing import Annotated, Any, ClassVar, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from protocol import keys

Sysid = Annotated[int, Field(ge=keys.SYSID_MIN, le=keys.SYSID_MAX)]
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Edge = tuple[Sysid, Sysid]
JsonScalar = str | int | float | bool | None

#: Largest payload the decoders accept, bytes (commands and telemetry are a few hundred bytes).
#: Most edges an undirected graph over the largest formation (253 followers) can have.
MAX_EDGES = 253 * 252 // 2
#: Largest payload decoded: an event holds two graphs, each up to MAX_EDGES edges (~10 bytes each).
MAX_PAYLOAD_BYTES = 1024 * 1024


class PayloadError(ValueError):
    """A payload that is not valid JSON of the expected schema; the message names the field."""


def _loc(loc: tuple[int | str, ...], tags: frozenset[str] = frozenset()) -> str:
    return ".".join(str(p) for p in loc if not (isinstance(p, str) and p in tags)) or "payload"


def format_validation_error(exc: ValidationError, tags: frozenset[str] = frozenset()) -> str:
    """One line: ``field.path: message (got value)`` for the first errors, ``; `` separated.

    ``tags`` are discriminator values pydantic inserts into error locations; they are left out.
    """
    parts = []
    for err in exc.errors()[:3]:
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        got = err.get("input")
        where = _loc(tuple(err.get("loc", ())), tags)
        if err.get("type") in ("missing", "extra_forbidden") or isinstance(got, dict | list):
            parts.append(f"{where}: {msg}")
        else:
            parts.append(f"{where}: {msg} (got {short_repr(got)})")
    more = len(exc.errors()) - 3
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def short_repr(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def load_json_object(payload: bytes | bytearray | str) -> dict[str, Any]:
    """Parse ``payload`` as one JSON object (UTF-8, no NaN/Infinity); PayloadError otherwise."""
    if isinstance(payload, bytes | bytearray):
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise PayloadError(f"payload: {len(payload)} bytes is more than {MAX_PAYLOAD_BYTES}")
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise PayloadError(f"payload: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    elif isinstance(payload, str):
        text = payload
    else:
        raise PayloadError(f"payload: expected bytes or str, got {type(payload).__name__}")
    if not text.strip():
        raise PayloadError("payload: empty (expected a JSON object)")

    def _no_constant(name: str) -> object:
        raise PayloadError(f"payload: bad JSON: {name} is not a number JSON allows")

    try:
        obj = json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise PayloadError(f"payload: bad JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise PayloadError("payload: bad JSON: nested too deeply") from None
    if not isinstance(obj, dict):
        raise PayloadError(f"payload: expected a JSON object, got {type(obj).__name__}")
    return obj


def check_schema(obj: dict[str, Any], expected: str) -> None:
    if "schema" not in obj:
        raise PayloadError(f"schema: missing (expected {expected!r})")
    if obj["schema"] != expected:
        raise PayloadError(f"schema: expected {expected!r}, got {short_repr(obj['schema'])}")


class Payload(BaseModel):
    """Base of every payload: frozen, unknown fields refused, finite numbers, JSON with ``schema``."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True, allow_inf_nan=False)
    SCHEMA: ClassVar[str] = ""
    #: Discriminator values pydantic puts in error locations (left out of messages).
    _TAGS: ClassVar[frozenset[str]] = frozenset()

    def to_json(self) -> bytes:
        """The wire form: compact UTF-8 JSON with the ``schema`` field."""
        return self.model_dump_json(by_alias=True).encode()

    def to_dict(self) -> dict[str, Any]:
        """The JSON object as plain Python (``schema`` included)."""
        return self.model_dump(mode="json", by_alias=True)

    @classmethod
    def from_json(cls, payload: bytes | bytearray | str) -> Self:
        """Decode the wire form; PayloadError (one line, naming the field) when it does not fit."""
        obj = load_json_object(payload)
        check_schema(obj, cls.SCHEMA)
        raw = payload if isinstance(payload, str) else bytes(payload)
        try:
            return cls.model_validate_json(raw)
        except ValidationError as exc:
            raise PayloadError(format_validation_error(exc, cls._TAGS)) from None
