"""Talking to a ground station over Zenoh as a client: send a command, fetch the configuration.

Used by ``gcs cmd`` / ``gcs drill`` and by tests and the demo. A client session connects to one
endpoint (the service's embedded peer or a router); it is opened, used and closed per call.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

import zenoh

from gcs.bus.settings import DEFAULT_ENDPOINT, SessionSettings
from gcs.bus.zutil import first_line, zenoh_config
from protocol import keys
from protocol.messages import Command, CommandReply, ConfigMsg, PayloadError


class NoAnswer(RuntimeError):
    """Nothing answered the query in time (no ground station, or the endpoint is unreachable)."""


class ConfigUnavailable(RuntimeError):
    """The ground station answered the config query with an error (no configuration yet)."""


@contextmanager
def client_session(connect: str = DEFAULT_ENDPOINT, *, allow_remote: bool = False,
                   timeout_s: float = 3.0) -> Iterator[zenoh.Session]:
    """A client session to ``connect``, retried until ``timeout_s`` (the service may be starting);
    NoAnswer when it cannot connect; closed on exit."""
    settings = SessionSettings(mode="client", connect=(connect,), allow_remote=allow_remote)
    deadline = time.monotonic() + timeout_s
    last = ""
    while True:
        try:
            session = zenoh.open(zenoh_config(settings.entries()))
            break
        except zenoh.ZError as exc:
            last = first_line(exc)
        if time.monotonic() + 0.2 > deadline:
            raise NoAnswer(f"no ground station answered on {connect} within {timeout_s:g} s "
                           f"(cannot connect: {last})")
        time.sleep(0.2)
    try:
        yield session
    finally:
        session.close()


def _query(session: zenoh.Session, key: str, payload: bytes | None, deadline: float,
           connect: str, timeout_s: float) -> list[tuple[bool, bytes]]:
    """``(ok, payload)`` of the replies to one get, retried while no queryable matches."""
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise NoAnswer(f"no ground station answered on {connect} within {timeout_s:g} s")
        replies = session.get(key, payload=payload, timeout=remaining) if payload is not None \
            else session.get(key, timeout=remaining)
        out = []
        for reply in replies:
            sample, err = reply.ok, reply.err
            if sample is not None:
                out.append((True, sample.payload.to_bytes()))
            elif err is not None:
                out.append((False, err.payload.to_bytes()))
        if out:
            return out
        # No queryable matched (the get ends at once): the service may not have declared it yet.
        time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))


def send_command(cmd: Command, *, formation_id: str = keys.DEFAULT_FORMATION_ID,
                 connect: str = DEFAULT_ENDPOINT, timeout_s: float = 3.0,
                 allow_remote: bool = False) -> CommandReply:
    """Send ``cmd`` as a query to ``formation/<id>/cmd/<verb>`` and return the ground station's reply.

    NoAnswer when nothing answers within ``timeout_s``. A reply that is not a CommandReply comes
    back as a failed CommandReply naming the problem."""
    key = keys.cmd(formation_id, cmd.cmd)
    deadline = time.monotonic() + timeout_s
    with client_session(connect, allow_remote=allow_remote, timeout_s=timeout_s) as session:
        replies = _query(session, key, cmd.to_json(), deadline, connect, timeout_s)
    try:
        return CommandReply.from_json(replies[0][1])
    except PayloadError as exc:
        return CommandReply.failure(cmd.cmd, f"the ground station's reply is not a CommandReply: {exc}")


def fetch_config(*, formation_id: str = keys.DEFAULT_FORMATION_ID, connect: str = DEFAULT_ENDPOINT,
                 timeout_s: float = 3.0, allow_remote: bool = False) -> ConfigMsg:
    """The ground station's configuration (queryable ``config``). NoAnswer when nothing answers,
    ConfigUnavailable when it has none yet, PayloadError when the answer is not a ConfigMsg."""
    deadline = time.monotonic() + timeout_s
    with client_session(connect, allow_remote=allow_remote, timeout_s=timeout_s) as session:
        ok, payload = _query(session, keys.config(formation_id), None, deadline, connect, timeout_s)[0]
    if not ok:
        raise ConfigUnavailable(f"the ground station on {connect} has no configuration: "
                                f"{payload.decode('utf-8', 'replace')[:200]}")
    return ConfigMsg.from_json(payload)
