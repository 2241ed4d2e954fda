"""``gcs router``: a Zenoh router (eclipse-zenoh's router mode) for multi-host set-ups.

Explicit listen endpoints (default ``tcp/127.0.0.1:7447``), multicast scouting off. The service
(``--zenoh-connect``), ``gcs watch`` and ``gcs cmd`` connect to it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

import zenoh

from gcs.bus import auth
from gcs.bus.settings import BusConfigError, check_endpoints, router_entries
from gcs.bus.zutil import first_line, zenoh_config


class RouterError(RuntimeError):
    """The router could not start (e.g. its listen port is taken)."""


def run_router(listen: Sequence[str], stop: threading.Event, *, connect: Sequence[str] = (),
               allow_remote: bool = False, on_ready: Callable[[str], None] | None = None,
               credentials: auth.Credentials | None = None) -> None:
    """Run a router until ``stop`` is set. ``on_ready(zid)`` once it listens. With ``credentials``
    it holds the dictionary and the access-control rules of every formation (:mod:`gcs.bus.auth`).

    BusConfigError for a refused endpoint, RouterError when zenoh cannot open it."""
    if not listen:
        raise BusConfigError("a router needs at least one listen endpoint")
    entries = router_entries(check_endpoints(listen, "listen", allow_remote),
                             check_endpoints(connect, "connect", allow_remote))
    if credentials is not None:
        entries.update(auth.router_entries(credentials))
    try:
        session = zenoh.open(zenoh_config(entries))
    except zenoh.ZError as exc:
        raise RouterError(f"cannot listen on {', '.join(listen)}: {first_line(exc)}") from None
    try:
        if on_ready is not None:
            on_ready(str(session.zid()))
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
