"""The ground station's command and config queryables, served off the zenoh threads.

zenoh callbacks only ``put_nowait`` the query into :attr:`CommandServer.inbox` (a full inbox drops
the query, counted). The ``bus-commands`` thread decodes each command with
:func:`protocol.messages.decode_command`: a bad one is answered at once (``reply_err`` carrying a
:class:`CommandReply`) and never reaches the service; a good one is handed to the service's
handler ON ITS LOOP with ``loop.call_soon_threadsafe`` and the handler's reply is sent back. A
command the loop has not started within ``command_timeout_s`` (or when the bus shuts down) is
cancelled -- it will not run later -- and answered with an error.

Before a command reaches the loop it passes the role's rate limit (:class:`gcs.bus.limits.CommandLimiter`);
every refused command (undecodable, rate-limited, refused by the service) is counted in
:attr:`CommandServer.refusals`, which the service turns into one summary event per interval. With a
``service_key``, a query that carries a nonce as its attachment is answered with the reply's MAC
(:func:`gcs.bus.auth.reply_attachment`), so the tool can tell this service from an impostor.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import queue
import threading
import time
from collections.abc import Callable

import zenoh

from gcs.bus import auth
from gcs.bus.limits import CommandLimiter, RefusalSummary
from gcs.bus.zutil import log, quietly
from protocol import keys
from protocol.messages import Command, CommandError, CommandReply, decode_command

OnCommand = Callable[[Command], CommandReply]
COUNTERS = ("commands_ok", "commands_failed", "commands_rejected", "commands_dropped", "config_queries",
            "commands_rate_limited")


class CommandServer:
    """Answers ``formation/<id>/cmd/**`` and ``formation/<id>/config`` queries."""

    def __init__(self, formation_id: str, *, command_timeout_s: float, inbox_size: int,
                 bus_stopping: threading.Event, service_key: bytes | None = None,
                 limiter: CommandLimiter | None = None, refusals: RefusalSummary | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.command_timeout_s = command_timeout_s
        self.service_key = service_key
        self.limiter = limiter
        self.refusals = refusals if refusals is not None else RefusalSummary(5.0)
        self.clock = clock
        self.inbox: queue.Queue[tuple[str, zenoh.Query]] = queue.Queue(maxsize=inbox_size)
        self.counts = dict.fromkeys(COUNTERS, 0)
        self.in_flight = 0
        self._bus_stopping = bus_stopping
        self._stop = threading.Event()
        self._config: bytes | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handler: OnCommand | None = None
        self._thread: threading.Thread | None = None
        self._key_cmd_prefix = keys.formation(formation_id) + "/cmd/"
        self._key_config = keys.config(formation_id)

    def start(self, loop: asyncio.AbstractEventLoop, handler: OnCommand) -> None:
        self._loop, self._handler = loop, handler
        self._thread = threading.Thread(target=self._serve, name="bus-commands", daemon=True)
        self._thread.start()

    def set_config(self, payload: bytes) -> None:
        self._config = payload

    # zenoh callbacks: hand the query over, never block, never call zenoh (bar dropping it)
    def on_cmd_query(self, query: zenoh.Query) -> None:
        self._hand_over("cmd", query)

    def on_config_query(self, query: zenoh.Query) -> None:
        self._hand_over("config", query)

    def _hand_over(self, kind: str, query: zenoh.Query) -> None:
        try:
            self.inbox.put_nowait((kind, query))
        except queue.Full:
            self.counts["commands_dropped"] += 1
            quietly(query.drop)

    def stop(self, timeout_s: float) -> None:
        """Stop the thread (a command waiting for the loop is cancelled) and drop what is pending."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout_s)
        while True:
            try:
                _, q = self.inbox.get_nowait()
            except queue.Empty:
                return
            quietly(q.drop)

    def _serve(self) -> None:
        while True:
            try:
                kind, query = self.inbox.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            try:
                self._answer(kind, query)
            except Exception:
                log.exception("bus: answering a query failed")
            finally:
                quietly(query.drop)

    def _sign(self, query: zenoh.Query, reply: CommandReply) -> CommandReply:
        """``reply`` with the MAC of the nonce the query carried (unchanged without key or nonce)."""
        if self.service_key is None or query.attachment is None:
            return reply
        return auth.sign_reply(self.service_key, query.attachment.to_bytes(), reply)

    def _config_attachment(self, query: zenoh.Query, payload: bytes) -> bytes | None:
        if self.service_key is None or query.attachment is None:
            return None
        return auth.sample_attachment(self.service_key, "config:" + query.attachment.to_bytes().hex(),
                                      payload)

    def _answer(self, kind: str, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        if kind == "config":
            self.counts["config_queries"] += 1
            if self._config is None:
                query.reply_err(b"no configuration published yet")
            else:
                query.reply(self._key_config, self._config, encoding=zenoh.Encoding.APPLICATION_JSON,
                            attachment=self._config_attachment(query, self._config))
            return
        payload = query.payload.to_bytes() if query.payload is not None else b""
        verb = key[len(self._key_cmd_prefix):] if key.startswith(self._key_cmd_prefix) else ""
        if verb not in keys.COMMAND_VERBS:
            if not payload:
                return  # e.g. a wildcard get on formation/<id>/**: only the config answers
            reply = CommandReply.failure(
                None, f"key: commands go to {self._key_cmd_prefix}<verb> with verb one of "
                      f"{', '.join(keys.COMMAND_VERBS)}; got {key!r}")
        else:
            reply = self._execute(verb, payload)
        body = self._sign(query, reply).to_json()
        if reply.ok:
            query.reply(key, body, encoding=zenoh.Encoding.APPLICATION_JSON)
        else:
            self.refusals.add(verb or None, reply.error or "refused", self.clock())
            query.reply_err(body, encoding=zenoh.Encoding.APPLICATION_JSON)

    def _execute(self, verb: str, payload: bytes) -> CommandReply:
        try:
            cmd = decode_command(payload)
        except CommandError as exc:
            self.counts["commands_rejected"] += 1
            return CommandReply.failure(verb, str(exc))
        if cmd.cmd != verb:
            self.counts["commands_rejected"] += 1
            return CommandReply.failure(verb, f"cmd: {cmd.cmd!r} sent to the key of {verb!r}")
        if self.limiter is not None and not self.limiter.allow(verb, self.clock()):
            self.counts["commands_rate_limited"] += 1
            return CommandReply.failure(verb, "rate limited: too many commands of this role; try again "
                                              "in a moment")
        self.in_flight = 1
        try:
            reply = self._dispatch(cmd)
        finally:
            self.in_flight = 0
        self.counts["commands_ok" if reply.ok else "commands_failed"] += 1
        return reply

    def _dispatch(self, cmd: Command) -> CommandReply:
        """Run ``on_command(cmd)`` on the service loop and wait for it (bounded, interruptible)."""
        loop, handler = self._loop, self._handler
        if loop is None or handler is None:
            return CommandReply.failure(cmd.cmd, "the ground station is not accepting commands")
        fut: concurrent.futures.Future[CommandReply] = concurrent.futures.Future()

        def run() -> None:
            if not fut.set_running_or_notify_cancel():
                return  # the bus gave up waiting: do not execute a command reported as failed
            try:
                fut.set_result(handler(cmd))
            except Exception as exc:
                fut.set_exception(exc)

        try:
            loop.call_soon_threadsafe(run)
        except RuntimeError:
            return CommandReply.failure(cmd.cmd, "the ground station loop is not running")
        deadline = time.monotonic() + self.command_timeout_s
        while True:
            try:
                result = fut.result(timeout=0.05)
                break
            except TimeoutError:
                stopping = self._stop.is_set() or self._bus_stopping.is_set()
                if not stopping and time.monotonic() < deadline:
                    continue
                if fut.cancel():
                    why = "shutting down" if stopping else f"busy for {self.command_timeout_s:g} s"
                    return CommandReply.failure(cmd.cmd, f"not executed: the ground station is {why}")
                if time.monotonic() > deadline + self.command_timeout_s:
                    return CommandReply.failure(cmd.cmd, "timed out while executing")
            except Exception as exc:
                log.error("bus: on_command(%s) raised %s: %s", cmd.cmd, type(exc).__name__, exc)
                return CommandReply.failure(cmd.cmd, f"internal error: {type(exc).__name__}: {exc}")
        if not isinstance(result, CommandReply):
            return CommandReply.failure(cmd.cmd, f"internal error: on_command returned "
                                                 f"{type(result).__name__}, not a CommandReply")
        return result
