"""Talking to a ground station over Zenoh as a client: send a command, fetch the configuration.

Used by ``gcs cmd`` / ``gcs drill`` and by tests and the demo. A client session connects to one
endpoint (the service's embedded peer or a router); it is opened, used and closed per call.

Credentials (:mod:`gcs.bus.auth`) are read from the user's credentials file unless given; the
session authenticates as the role that may send the command (``operate`` or ``drill``; ``watch``
for the configuration). Every query carries a fresh nonce; a reply counts only when it carries the
service's MAC over that nonce (:func:`gcs.bus.auth.reply_genuine`): an impostor bound to the
endpoint, or a rogue queryable answering next to the service, raises :class:`NotTheService` (or is
ignored when the real service answers too). ``auth=False``: a service without credentials
(``bus.auth = false``): no authentication, nothing verified.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import zenoh

from gcs.bus import auth as _auth
from gcs.bus.settings import DEFAULT_ENDPOINT, SessionSettings
from gcs.bus.zutil import first_line, zenoh_config
from protocol import keys
from protocol.messages import Command, CommandReply, ConfigMsg, PayloadError


class NoAnswer(RuntimeError):
    """Nothing answered the query in time (no ground station, or the endpoint is unreachable)."""


class ConfigUnavailable(RuntimeError):
    """The ground station answered the config query with an error (no configuration yet)."""


class NotTheService(RuntimeError):
    """Something answered, but not the ground station of these credentials (no valid MAC)."""


def _credentials(auth: bool, credentials: _auth.Credentials | None,
                 credentials_dir: str | None) -> _auth.Credentials | None:
    if not auth:
        return None
    return credentials if credentials is not None else _auth.load(credentials_dir)


@contextmanager
def client_session(connect: str = DEFAULT_ENDPOINT, *, allow_remote: bool = False,
                   timeout_s: float = 3.0, credentials: _auth.Credentials | None = None,
                   user: str = "watch") -> Iterator[zenoh.Session]:
    """A client session to ``connect`` (authenticated as ``user`` with ``credentials``), retried until
    ``timeout_s`` (the service may be starting); NoAnswer when it cannot connect; closed on exit."""
    settings = SessionSettings(mode="client", connect=(connect,), allow_remote=allow_remote)
    entries = settings.entries()
    if credentials is not None:
        entries.update(_auth.client_entries(credentials, user))
    deadline = time.monotonic() + timeout_s
    last = ""
    while True:
        try:
            session = zenoh.open(zenoh_config(entries))
            break
        except zenoh.ZError as exc:
            last = first_line(exc)
        if time.monotonic() + 0.2 > deadline:
            why = (f"; as user {user!r} of {credentials.path}: wrong or rotated credentials are refused "
                   "at connection too") if credentials is not None else ""
            raise NoAnswer(f"no ground station answered on {connect} within {timeout_s:g} s "
                           f"(cannot connect: {last}{why})")
        time.sleep(0.2)
    try:
        yield session
    finally:
        session.close()


@dataclass(frozen=True)
class _Reply:
    ok: bool
    payload: bytes
    attachment: bytes | None
    replier: str | None


def _query(session: zenoh.Session, key: str, payload: bytes | None, deadline: float,
           connect: str, timeout_s: float, nonce: bytes | None = None, why: str = "") -> list[_Reply]:
    """The replies to one get (every queryable, none consolidated away), retried while none matches."""
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise NoAnswer(f"no ground station answered on {connect} within {timeout_s:g} s{why}")
        replies = session.get(key, payload=payload, timeout=remaining, attachment=nonce,
                              target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE)
        out = []
        for reply in replies:
            sample, err = reply.ok, reply.err
            rid = getattr(reply, "replier_id", None)
            replier = str(rid.zid) if rid is not None else None
            if sample is not None:
                att = sample.attachment.to_bytes() if sample.attachment is not None else None
                out.append(_Reply(True, sample.payload.to_bytes(), att, replier))
            elif err is not None:
                out.append(_Reply(False, err.payload.to_bytes(), None, replier))
        if out:
            return out
        # No queryable matched (the get ends at once): the service may not have declared it yet.
        time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))


def _impostor(connect: str, creds: _auth.Credentials, replies: list[_Reply]) -> NotTheService:
    who = ", ".join(sorted({r.replier or "unknown zid" for r in replies}))
    expected = creds.service_zid or "unknown"
    return NotTheService(
        f"a reply on {connect} did not come from the ground station of {creds.path} (no valid service "
        f"MAC; replier {who}, the service's last recorded zid {expected}): an impostor on the endpoint, "
        "a rogue queryable, or a service started with other credentials; nothing was confirmed")


def send_command(cmd: Command, *, formation_id: str = keys.DEFAULT_FORMATION_ID,
                 connect: str = DEFAULT_ENDPOINT, timeout_s: float = 3.0,
                 allow_remote: bool = False, auth: bool = True,
                 credentials: _auth.Credentials | None = None, credentials_dir: str | None = None,
                 role: str | None = None) -> CommandReply:
    """Send ``cmd`` as a query to ``formation/<id>/cmd/<verb>`` and return the ground station's reply.

    Authenticated as ``role`` (default: the role of the verb) with ``credentials`` (default: the
    file in ``credentials_dir`` or the user's default directory; AuthError when there is none).
    NoAnswer when nothing answers within ``timeout_s`` (also what a role without the verb gets: the
    service's access control drops the query); NotTheService when only replies without the
    service's MAC came. A reply that is not a CommandReply comes back as a failed CommandReply."""
    creds = _credentials(auth, credentials, credentials_dir)
    key = keys.cmd(formation_id, cmd.cmd)
    user = role or (_auth.role_for(creds, cmd.cmd) if creds is not None else "operate")
    why = f" (as role {user!r}: a role that may not send {cmd.cmd} gets no answer)" if creds else ""
    nonce = _auth.new_nonce() if creds is not None else None
    deadline = time.monotonic() + timeout_s
    with client_session(connect, allow_remote=allow_remote, timeout_s=timeout_s, credentials=creds,
                        user=user) as session:
        replies = _query(session, key, cmd.to_json(), deadline, connect, timeout_s, nonce, why)
    parsed: list[CommandReply] = []
    for r in replies:
        try:
            parsed.append(CommandReply.from_json(r.payload))
        except PayloadError as exc:
            if creds is None:
                return CommandReply.failure(cmd.cmd, "the ground station's reply is not a "
                                                     f"CommandReply: {exc}")
    if creds is None or nonce is None:
        return parsed[0]
    genuine = [p for p in parsed if _auth.reply_genuine(creds.service_key, nonce, p)]
    if not genuine:
        raise _impostor(connect, creds, replies)
    return genuine[0]


def fetch_config(*, formation_id: str = keys.DEFAULT_FORMATION_ID, connect: str = DEFAULT_ENDPOINT,
                 timeout_s: float = 3.0, allow_remote: bool = False, auth: bool = True,
                 credentials: _auth.Credentials | None = None,
                 credentials_dir: str | None = None) -> ConfigMsg:
    """The ground station's configuration (queryable ``config``). NoAnswer when nothing answers,
    ConfigUnavailable when it has none yet, NotTheService when the answer lacks the service's MAC,
    PayloadError when the answer is not a ConfigMsg."""
    creds = _credentials(auth, credentials, credentials_dir)
    nonce = _auth.new_nonce() if creds is not None else None
    deadline = time.monotonic() + timeout_s
    with client_session(connect, allow_remote=allow_remote, timeout_s=timeout_s, credentials=creds,
                        user=_auth.role_for(creds, None) if creds is not None else "watch") as session:
        replies = _query(session, keys.config(formation_id), None, deadline, connect, timeout_s, nonce)
    if creds is not None and nonce is not None:
        good = [r for r in replies if r.ok and _auth.verify_sample(
            creds.service_key, "config:" + nonce.hex(), r.payload, r.attachment)]
        if not good and all(r.ok for r in replies):
            raise _impostor(connect, creds, replies)
        replies = good or replies
    first = replies[0]
    if not first.ok:
        raise ConfigUnavailable(f"the ground station on {connect} has no configuration: "
                                f"{first.payload.decode('utf-8', 'replace')[:200]}")
    return ConfigMsg.from_json(first.payload)
