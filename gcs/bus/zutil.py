"""Small zenoh helpers shared by the bus, the client, the router and ``gcs watch``."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import Any

import zenoh

log = logging.getLogger("gcs.bus")


def zenoh_config(entries: dict[str, Any]) -> zenoh.Config:
    """A ``zenoh.Config`` from ``key path -> value`` entries (documented Config API: insert_json5)."""
    conf = zenoh.Config()
    for key, value in entries.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message, without the Rust source locations zenoh appends."""
    text = str(exc).strip().splitlines()
    first = text[0] if text else type(exc).__name__
    return first.split(" at /", 1)[0][:300]


def quietly(fn: Callable[[], Any]) -> None:
    """Call ``fn`` (an undeclare, close or drop), logging instead of raising: used in teardown."""
    try:
        fn()
    except Exception as exc:  # undeclare/close/drop after the session went away
        log.debug("bus: %s: %s", getattr(fn, "__name__", fn), exc)
