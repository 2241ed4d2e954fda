"""Zenoh key expressions of a formation, built by functions (never pasted together at call sites).

Everything lives under ``formation/<formation_id>/``::

    state/<sysid>     StateMsg, per vehicle, 10 Hz
    ace               AceMsg, 1 Hz and on change
    topology          TopologyMsg, on change (and periodically)
    link/<sysid>      LinkMsg, per vehicle, 1 Hz and on change
    event             EventMsg, every security decision and service-level event
    config            queryable: the service's ConfigMsg
    cmd/<verb>        queryable: commands (see COMMAND_VERBS), answered with a CommandReply

Pure and stdlib-only, so a third-party tool can build the same keys without importing ``gcs``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "formation"

#: The formation id every command-line tool and the service use when none is given.
DEFAULT_FORMATION_ID = "frftc"

#: Commands the ground station accepts, as the last chunk of ``cmd/<verb>``.
COMMAND_VERBS: tuple[str, ...] = ("set_topology", "isolate", "rejoin", "drill")

#: Vehicle system ids (MAVLink: 0 is broadcast, 255 the GCS).
SYSID_MIN, SYSID_MAX = 1, 254

#: Characters a formation id must not contain: key separators, zenoh wildcards/verbatim marks, '?#'.
_FORBIDDEN = re.compile(r"[/*$#?\s]")
_MAX_ID_LEN = 64


class KeyLayoutError(ValueError):
    """A formation id, sysid, verb or key that does not fit the key layout."""


def validate_formation_id(formation_id: str) -> str:
    """Return ``formation_id`` if usable as one key chunk; ValueError naming what is wrong otherwise."""
    if not isinstance(formation_id, str):
        raise KeyLayoutError(f"formation id must be a string, got {type(formation_id).__name__}")
    if not formation_id:
        raise KeyLayoutError("formation id must not be empty")
    if len(formation_id) > _MAX_ID_LEN:
        raise KeyLayoutError(
            f"formation id must be at most {_MAX_ID_LEN} characters, got {len(formation_id)}"
        )
    bad = _FORBIDDEN.search(formation_id)
    if bad is not None:
        raise KeyLayoutError(
            f"formation id {formation_id!r} must not contain {bad.group()!r} "
            "(no '/', '*', '$', '#', '?' or whitespace)"
        )
    return formation_id


def validate_sysid(sysid: int) -> int:
    if isinstance(sysid, bool) or not isinstance(sysid, int):
        raise KeyLayoutError(f"sysid must be an integer, got {sysid!r}")
    if not SYSID_MIN <= sysid <= SYSID_MAX:
        raise KeyLayoutError(f"sysid must lie in {SYSID_MIN}..{SYSID_MAX}, got {sysid}")
    return sysid


def validate_verb(verb: str) -> str:
    if verb not in COMMAND_VERBS:
        raise KeyLayoutError(f"unknown command verb {verb!r}; expected one of {', '.join(COMMAND_VERBS)}")
    return verb


def formation(formation_id: str) -> str:
    """``formation/<id>``: the prefix of every key of this formation."""
    return f"{ROOT}/{validate_formation_id(formation_id)}"


def everything(formation_id: str) -> str:
    """``formation/<id>/**``: every key of the formation (what ``gcs watch`` subscribes to)."""
    return f"{formation(formation_id)}/**"


def state(formation_id: str, sysid: int) -> str:
    return f"{formation(formation_id)}/state/{validate_sysid(sysid)}"


def state_all(formation_id: str) -> str:
    return f"{formation(formation_id)}/state/*"


def ace(formation_id: str) -> str:
    return f"{formation(formation_id)}/ace"


def topology(formation_id: str) -> str:
    return f"{formation(formation_id)}/topology"


def link(formation_id: str, sysid: int) -> str:
    return f"{formation(formation_id)}/link/{validate_sysid(sysid)}"


def link_all(formation_id: str) -> str:
    return f"{formation(formation_id)}/link/*"


def event(formation_id: str) -> str:
    return f"{formation(formation_id)}/event"


def config(formation_id: str) -> str:
    return f"{formation(formation_id)}/config"


def cmd(formation_id: str, verb: str) -> str:
    return f"{formation(formation_id)}/cmd/{validate_verb(verb)}"


def cmd_all(formation_id: str) -> str:
    """``formation/<id>/cmd/**``: the ground station's command queryable."""
    return f"{formation(formation_id)}/cmd/**"


#: Kinds of concrete keys :func:`parse` recognises.
KINDS: tuple[str, ...] = ("state", "ace", "topology", "link", "event", "config", "cmd")


@dataclass(frozen=True)
class ParsedKey:
    """A concrete key split into its parts. ``sysid`` for state/link, ``verb`` for cmd."""

    formation_id: str
    kind: str
    sysid: int | None = None
    verb: str | None = None


def parse(key: str) -> ParsedKey:
    """Split a concrete key of this layout; ValueError naming the problem for anything else."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeyLayoutError(f"key {key!r} is not under '{ROOT}/<formation_id>/'")
    fid = validate_formation_id(parts[1])
    kind, rest = parts[2], parts[3:]
    if kind in ("ace", "topology", "event", "config") and not rest:
        return ParsedKey(fid, kind)
    if kind in ("state", "link") and len(rest) == 1:
        if not rest[0].isdigit():
            raise KeyLayoutError(f"key {key!r}: sysid {rest[0]!r} is not an integer")
        return ParsedKey(fid, kind, sysid=validate_sysid(int(rest[0])))
    if kind == "cmd" and len(rest) == 1:
        return ParsedKey(fid, kind, verb=validate_verb(rest[0]))
    raise KeyLayoutError(f"key {key!r} does not match any key of the formation layout")
