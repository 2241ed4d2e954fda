"""The ground station's Zenoh bus: non-blocking publishing, the command queryable, resilience.

Threads and hand-offs (the service's asyncio tick never touches zenoh):

* ``publish_*`` (called on the service loop) only append to a deque and set an Event. State, ACE
  and link messages share a bounded drop-oldest queue (counted in ``dropped``); events and topology
  go to a separate queue that is never trimmed below ``reliable_limit`` (an overflow is logged and
  counted in ``reliable_dropped``) and are put with ``CongestionControl.BLOCK``.
* ``bus-session`` thread: opens the session (retrying in the background while it fails: listen
  port taken, client without a router), declares the queryables, does every ``put``, polls the
  connection state, and tears everything down in ``finally``: queryables, then the command
  thread, a last flush of events, publishers, and the session itself, in that order.
* ``bus-commands`` thread (:mod:`gcs.bus.commands`): zenoh query callbacks only hand the query
  over; bad commands are answered at once and never reach the service, good ones run
  ``on_command`` ON THE SERVICE LOOP (``loop.call_soon_threadsafe``) and return its reply.

Every event is appended to the :class:`gcs.eventlog.EventLog` (if given) before it is queued.

With ``credentials`` (:mod:`gcs.bus.auth`) the session authenticates (user ``service``; as an embedded
peer it holds the dictionary and the access-control rules of the roles), every sample carries the
service's MAC as its attachment, command replies carry theirs, and the zenoh id is written into the
credentials file once the session is open. ``require_listen``: when the session cannot open its
listen endpoints (taken by another process), :meth:`Bus.start` raises :class:`BusStartError` instead
of retrying in the background: a service must not fly on without its bus while an impostor holds
its endpoint.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

from gcs.bus import auth
from gcs.bus.commands import CommandServer, OnCommand
from gcs.bus.limits import CommandLimiter, RefusalSummary
from gcs.bus.settings import SessionSettings
from gcs.bus.zutil import first_line, log, quietly, zenoh_config
from gcs.eventlog import EventLog
from protocol import keys
from protocol.messages import (
    AceMsg,
    ConfigMsg,
    EventMsg,
    LinkMsg,
    Payload,
    StateMsg,
    TopologyMsg,
)

OnConnectivity = Callable[[bool], None]


class BusStartError(RuntimeError):
    """The bus could not open its listen endpoint at start (taken, or not bindable)."""


@dataclass(frozen=True)
class BusStatus:
    """A snapshot of the bus. ``connected``: the session is open and, when connect endpoints are
    configured, at least one router/peer is reached (an embedded peer is connected once open)."""

    session_open: bool
    connected: bool
    routers: int
    peers: int
    published: int
    dropped: int
    reliable_dropped: int
    put_errors: int
    queued: int
    reliable_queued: int
    reconnects: int
    open_failures: int
    commands_ok: int
    commands_failed: int
    commands_rejected: int
    commands_dropped: int
    commands_rate_limited: int
    commands_in_flight: int
    config_queries: int
    events_logged: int
    event_log_errors: int
    last_error: str | None


class Bus:
    """``Bus(formation_id, listen=..., connect=..., mode="peer", event_log=...)``; :meth:`start` it on
    the service loop, publish from the loop, :meth:`close` at the end (idempotent)."""

    def __init__(
        self,
        formation_id: str,
        *,
        listen: Sequence[str] | None = None,
        connect: Sequence[str] = (),
        mode: str = "peer",
        allow_remote: bool = False,
        event_log: EventLog | None = None,
        state_queue: int = 1024,
        reliable_limit: int = 100_000,
        command_timeout_s: float = 2.0,
        retry_period_s: float = 0.5,
        inbox_size: int = 1024,
        credentials: auth.Credentials | None = None,
        require_listen: bool = False,
        command_limits: dict[str, tuple[float, int]] | None = None,
        refused_summary_s: float = 5.0,
        open_wait_s: float = 10.0,
    ) -> None:
        self.formation_id = keys.validate_formation_id(formation_id)
        self.settings = SessionSettings(mode=mode, listen=listen, connect=tuple(connect),
                                        allow_remote=allow_remote)
        if state_queue < 1 or reliable_limit < 1 or inbox_size < 1:
            raise ValueError("state_queue, reliable_limit and inbox_size must be >= 1")
        if not command_timeout_s > 0 or not retry_period_s > 0:
            raise ValueError("command_timeout_s and retry_period_s must be > 0")
        self.event_log = event_log
        self.command_timeout_s = float(command_timeout_s)
        self.retry_period_s = float(retry_period_s)
        self.reliable_limit = int(reliable_limit)
        self._lossy: deque[Payload] = deque(maxlen=int(state_queue))
        self._reliable: deque[Payload] = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._close_lock = threading.Lock()
        self._closed = False
        self._started = False
        self._session: zenoh.Session | None = None
        self._queryables: list[Any] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._on_connectivity: OnConnectivity | None = None
        self._worker: threading.Thread | None = None
        self.credentials = credentials
        self.credentials_created = False  # set by whoever created them (the service says so)
        self.require_listen = bool(require_listen)
        self.open_wait_s = float(open_wait_s)
        self._first_open = threading.Event()
        self._first_open_error: str | None = None
        self.refusals = RefusalSummary(refused_summary_s)
        self._commands = CommandServer(
            self.formation_id, command_timeout_s=self.command_timeout_s, inbox_size=int(inbox_size),
            bus_stopping=self._stop, service_key=credentials.service_key if credentials else None,
            limiter=CommandLimiter(command_limits) if command_limits else None, refusals=self.refusals)
        # counters (each written by one thread only)
        self._n = dict.fromkeys(
            ("published", "dropped", "reliable_dropped", "put_errors", "reconnects", "open_failures",
             "events_logged", "event_log_errors"), 0)
        self._routers = self._peers = 0
        self._connected = False
        self._ever_connected = False
        self._last_error: str | None = None
        self.zid: str | None = None

    # --- life cycle -------------------------------------------------------------------------------
    def start(self, loop: asyncio.AbstractEventLoop, on_command: OnCommand,
              on_connectivity: OnConnectivity | None = None) -> None:
        """Start the bus threads; returns at once and never raises because of zenoh.

        ``on_command(cmd) -> CommandReply`` runs on ``loop``; so does ``on_connectivity(connected)``
        on every change of :attr:`BusStatus.connected`. With ``require_listen``, waits for the first
        open (at most ``open_wait_s``) and raises :class:`BusStartError` when it failed."""
        if self._started:
            raise RuntimeError("Bus.start() called twice")
        if self._closed:
            raise RuntimeError("Bus.start() after close()")
        self._started = True
        self._loop, self._on_connectivity = loop, on_connectivity
        self._worker = threading.Thread(target=self._run, name="bus-session", daemon=True)
        self._commands.start(loop, on_command)
        self._worker.start()
        if self.require_listen and self.settings.listen:
            if not self._first_open.wait(self.open_wait_s):
                self.close()
                raise BusStartError(f"the zenoh session did not open within {self.open_wait_s:g} s "
                                    f"({self.settings.describe()})")
            if self._first_open_error is not None:
                self.close()
                raise BusStartError(self._first_open_error)

    def close(self, timeout_s: float = 5.0) -> None:
        """Undeclare queryables and publishers, then close the session; join the threads. Idempotent."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._wake.set()
        worker = self._worker
        try:
            if worker is not None:
                worker.join(timeout_s)
                if worker.is_alive():
                    log.error("bus: the session thread did not stop within %.1f s", timeout_s)
        finally:
            self._commands.stop(max(0.1, timeout_s / 2))

    async def aclose(self) -> None:
        """:meth:`close` from a coroutine, off the loop (the loop keeps running meanwhile)."""
        await asyncio.get_running_loop().run_in_executor(None, self.close)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- publishing (service loop; never blocks) ---------------------------------------------------
    def publish_state(self, msg: StateMsg) -> None:
        if msg.formation_id != self.formation_id:
            raise ValueError(f"StateMsg.formation_id {msg.formation_id!r} is not this bus's "
                             f"{self.formation_id!r}")
        self._lossy_put(msg)

    def publish_ace(self, msg: AceMsg) -> None:
        self._lossy_put(msg)

    def publish_link(self, msg: LinkMsg) -> None:
        self._lossy_put(msg)

    def publish_topology(self, msg: TopologyMsg) -> None:
        self._reliable_put(msg)

    def publish_event(self, msg: EventMsg) -> None:
        """Append the event to the log first (so it survives a bus outage), then queue it."""
        if self.event_log is not None:
            try:
                self.event_log.write(msg)
                self._n["events_logged"] += 1
            except (OSError, ValueError) as exc:
                self._n["event_log_errors"] += 1
                log.error("bus: event log write failed: %s", exc)
        self._reliable_put(msg)

    def set_config(self, msg: ConfigMsg) -> None:
        """The configuration the ``config`` queryable answers with from now on."""
        self._commands.set_config(msg.to_json())

    def _lossy_put(self, msg: Payload) -> None:
        if self._closed:
            return
        if len(self._lossy) == self._lossy.maxlen:
            self._n["dropped"] += 1  # the append below evicts the oldest
        self._lossy.append(msg)
        self._wake.set()

    def _reliable_put(self, msg: Payload) -> None:
        if self._closed:
            return
        if len(self._reliable) >= self.reliable_limit:
            self._reliable.popleft()
            self._n["reliable_dropped"] += 1
            if self._n["reliable_dropped"] in (1, 10, 100) or self._n["reliable_dropped"] % 1000 == 0:
                log.error("bus: reliable queue over %d: %d events/topologies dropped (still in the log)",
                          self.reliable_limit, self._n["reliable_dropped"])
        self._reliable.append(msg)
        self._wake.set()

    def status(self) -> BusStatus:
        n = self._n
        return BusStatus(
            session_open=self._session is not None, connected=self._connected,
            routers=self._routers, peers=self._peers, queued=len(self._lossy),
            reliable_queued=len(self._reliable), last_error=self._last_error,
            commands_in_flight=self._commands.in_flight, **self._commands.counts, **n,
        )

    # --- session thread -----------------------------------------------------------------------------
    def _run(self) -> None:
        next_poll = 0.0
        try:
            while not self._stop.is_set():
                if self._session is None:
                    if not self._open():
                        self._stop.wait(self.retry_period_s)
                        continue
                    next_poll = 0.0
                if not (self._reliable or self._lossy):
                    self._wake.wait(0.1)
                self._wake.clear()
                self._drain()
                now = time.monotonic()
                if now >= next_poll:
                    self._poll_connection()
                    next_poll = now + 0.25
        except Exception:  # never let the thread die silently
            log.exception("bus: session thread failed")
        finally:
            self._teardown()

    def session_entries(self) -> dict[str, Any]:
        """The zenoh configuration of the session: endpoints, scouting, and the credentials' entries."""
        entries = self.settings.entries()
        if self.credentials is not None:
            entries.update(auth.service_entries(self.credentials, listens=bool(self.settings.listen)))
        return entries

    def _open(self) -> bool:
        try:
            session = zenoh.open(zenoh_config(self.session_entries()))
        except Exception as exc:
            self._n["open_failures"] += 1
            msg = f"cannot open the zenoh session ({self.settings.describe()}): {first_line(exc)}"
            if self.require_listen and self.settings.listen and not self._first_open.is_set():
                self._first_open_error = msg
                self._first_open.set()
                self._stop.set()  # start() raises; nothing to retry
                return False
            if msg != self._last_error or self._n["open_failures"] % 60 == 1:
                log.warning("bus: %s; retrying every %.1f s", msg, self.retry_period_s)
            self._last_error = msg
            return False
        try:
            self._queryables.append(session.declare_queryable(keys.cmd_all(self.formation_id),
                                                              self._commands.on_cmd_query))
            self._queryables.append(session.declare_queryable(keys.config(self.formation_id),
                                                              self._commands.on_config_query))
        except Exception as exc:
            self._last_error = f"cannot declare the queryables: {first_line(exc)}"
            log.warning("bus: %s", self._last_error)
            self._undeclare_all()
            quietly(session.close)
            return False
        self._session = session
        self._last_error = None
        self.zid = str(session.zid())
        self._first_open.set()
        if self.credentials is not None:
            try:
                self.credentials = auth.record_service(
                    self.credentials, zid=self.zid, formation_id=self.formation_id,
                    listen=list(self.settings.listen or ()), connect=list(self.settings.connect),
                    pid=os.getpid(), started_unix_s=time.time())
            except auth.AuthError as exc:
                log.warning("bus: %s", exc)
        log.info("bus: zenoh session open (%s), formation %s", self.settings.describe(), self.formation_id)
        return True

    def _drain(self, deadline: float | None = None, budget: int = 5000) -> None:
        """Put what is queued, events and topology first; at most ``budget`` messages per pass so
        the connection poll still runs under a flood. With a ``deadline`` (shutdown) only the
        reliable queue is flushed."""
        for _ in range(budget):
            if deadline is not None and time.monotonic() > deadline:
                return
            if self._reliable:
                self._put(self._reliable.popleft(), zenoh.CongestionControl.BLOCK)
            elif self._lossy and deadline is None:
                self._put(self._lossy.popleft(), zenoh.CongestionControl.DROP)
            else:
                return

    def _key_of(self, msg: Payload) -> str:
        fid = self.formation_id
        if isinstance(msg, StateMsg):
            return keys.state(fid, msg.sysid)
        if isinstance(msg, LinkMsg):
            return keys.link(fid, msg.sysid)
        if isinstance(msg, AceMsg):
            return keys.ace(fid)
        if isinstance(msg, TopologyMsg):
            return keys.topology(fid)
        if isinstance(msg, EventMsg):
            return keys.event(fid)
        raise TypeError(f"no key for {type(msg).__name__}")

    def _put(self, msg: Payload, congestion: zenoh.CongestionControl) -> None:
        session = self._session
        if session is None:
            return
        try:
            key = self._key_of(msg)
            pub = self._publishers.get(key)
            if pub is None:
                pub = session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON,
                                                congestion_control=congestion)
                self._publishers[key] = pub
            body = msg.to_json()
            if self.credentials is not None:
                pub.put(body, attachment=auth.sample_attachment(self.credentials.service_key, key, body))
            else:
                pub.put(body)
            self._n["published"] += 1
        except Exception as exc:
            self._n["put_errors"] += 1
            self._last_error = f"put failed: {first_line(exc)}"
            if self._n["put_errors"] in (1, 10, 100) or self._n["put_errors"] % 1000 == 0:
                log.warning("bus: %s (%d so far)", self._last_error, self._n["put_errors"])

    def _poll_connection(self) -> None:
        session = self._session
        if session is None:
            return
        try:
            info = session.info
            self._routers, self._peers = len(info.routers_zid()), len(info.peers_zid())
        except Exception as exc:
            self._last_error = f"session info failed: {first_line(exc)}"
            return
        connected = not self.settings.connect or (self._routers + self._peers) > 0
        if connected == self._connected:
            return
        self._connected = connected
        if connected:
            if self._ever_connected:
                self._n["reconnects"] += 1
                log.warning("bus: reconnected (%d routers, %d peers)", self._routers, self._peers)
            else:
                log.info("bus: connected (%d routers, %d peers)", self._routers, self._peers)
            self._ever_connected = True
        else:
            log.warning("bus: lost every router/peer of %s; zenoh keeps retrying",
                        ", ".join(self.settings.connect))
        self._notify_connectivity(connected)

    def _notify_connectivity(self, connected: bool) -> None:
        cb, loop = self._on_connectivity, self._loop
        if cb is None or loop is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop is closed
            loop.call_soon_threadsafe(cb, connected)

    def _teardown(self) -> None:
        session = self._session
        try:
            self._undeclare_queryables()
        finally:
            try:
                self._commands.stop(self.command_timeout_s + 1.0)
                if session is not None:
                    self._drain(deadline=time.monotonic() + 1.0)  # last events and topology
            finally:
                self._undeclare_all()
                self._session = None
                self._connected = False
                if session is not None:
                    quietly(session.close)

    def _undeclare_queryables(self) -> None:
        qs, self._queryables = self._queryables, []
        for q in qs:
            quietly(q.undeclare)

    def _undeclare_all(self) -> None:
        self._undeclare_queryables()
        pubs, self._publishers = self._publishers, {}
        for p in pubs.values():
            quietly(p.undeclare)

