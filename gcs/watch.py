"""``gcs watch``: a live terminal view of a formation from its Zenoh keys.

:class:`WatchModel` folds decoded payloads into the latest picture (no I/O); :func:`render_plain`
and :func:`render_rich` draw it; :func:`run_watch` subscribes (a client session to the service's
peer or a router), redraws with ``rich.live`` on a terminal, and prints a plain snapshot every
``interval_s`` when stdout is not a TTY (pipes, tests). Ctrl-C or SIGTERM end it with exit code 0.

With credentials (:mod:`gcs.bus.auth`, read from the user's file unless given) the session
authenticates as ``watch`` and every sample's attachment must be the service's MAC over its key and
payload: a sample without it (an impostor's peer, a rogue publisher behind a router) is not folded
into the picture; it is counted and listed as FORGED.
"""

from __future__ import annotations

import contextlib
import queue
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import FrameType
from typing import IO, Any

from gcs.bus import auth
from protocol import keys
from protocol.messages import AceMsg, EventMsg, LinkMsg, PayloadError, StateMsg, TopologyMsg


@dataclass
class WatchModel:
    """The latest state/link per vehicle, ACE, topology and the last ``max_events`` events."""

    formation_id: str
    max_events: int = 8
    states: dict[int, StateMsg] = field(default_factory=dict)
    links: dict[int, LinkMsg] = field(default_factory=dict)
    ace: AceMsg | None = None
    topology: TopologyMsg | None = None
    events: deque[EventMsg] = field(default_factory=deque)
    received: int = 0
    undecodable: int = 0
    last_problem: str | None = None
    #: The service's MAC key (None: samples are not verified, e.g. a service without credentials).
    service_key: bytes | None = None
    forged: int = 0
    forged_samples: deque[str] = field(default_factory=lambda: deque(maxlen=4))

    def apply(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        """Fold one sample in; a foreign key or a payload that does not decode is counted, not fatal;
        with a ``service_key``, a sample without the service's MAC is counted and listed as forged."""
        self.received += 1
        if self.service_key is not None and not auth.verify_sample(self.service_key, key, payload,
                                                                   attachment):
            self.forged += 1
            text = payload[:120].decode("utf-8", "replace")
            self.forged_samples.append(f"FORGED {key}: {text}")
            return
        try:
            parsed = keys.parse(key)
            if parsed.formation_id != self.formation_id:
                raise ValueError(f"key {key!r} is not of formation {self.formation_id!r}")
            if parsed.kind == "state":
                s = StateMsg.from_json(payload)
                self.states[s.sysid] = s
            elif parsed.kind == "link":
                li = LinkMsg.from_json(payload)
                self.links[li.sysid] = li
            elif parsed.kind == "ace":
                self.ace = AceMsg.from_json(payload)
            elif parsed.kind == "topology":
                self.topology = TopologyMsg.from_json(payload)
            elif parsed.kind == "event":
                self.events.append(EventMsg.from_json(payload))
                while len(self.events) > self.max_events:
                    self.events.popleft()
            # config and cmd are queryables: nothing is published on them
        except (PayloadError, ValueError) as exc:
            self.undecodable += 1
            self.last_problem = f"{key}: {exc}"

    def sysids(self) -> list[int]:
        return sorted(set(self.states) | set(self.links))

    def vehicle_rows(self) -> list[list[str]]:
        rows = []
        for sysid in self.sysids():
            s, li = self.states.get(sysid), self.links.get(sysid)
            up = li.up if li is not None else (s.link_up if s is not None else None)
            age = li.age_s if li is not None else (s.link_age_s if s is not None else None)
            rows.append([
                str(sysid),
                s.role if s else "?",
                s.mode if s else "?",
                ("yes" if s.armed else "no") if s else "?",
                s.status if s else "?",
                "?" if up is None else ("up" if up else "DOWN"),
                "-" if age is None else f"{age:.2f}",
                f"{s.error_m[0]:.2f}" if s else "-",
                f"{s.error_m[1]:.2f}" if s else "-",
                f"{li.rate_hz:.0f}" if li else "-",
            ])
        return rows

    def ace_line(self) -> str:
        a = self.ace
        if a is None:
            return "ACE: -"
        flag = "  OVER THRESHOLD" if a.ace > a.threshold > 0 else ""
        return f"ACE {a.ace:.3g} m^2 s (threshold {a.threshold:g}, window {a.window_s:g} s){flag}"

    def topology_line(self) -> str:
        t = self.topology
        if t is None:
            return "topology: -"
        edges = " ".join(f"{a}-{b}" for a, b in t.edges) or "none"
        eig = " ".join(f"{e:.3g}" for e in t.eigenvalues) or "-"
        lo, hi = t.certified_interval
        cover = "covered" if t.covered else "NOT COVERED"
        gamma = f", gamma {t.gamma:.3g}" if t.gamma is not None else ""
        out = (f"topology {t.name} epoch {t.epoch}: edges {edges}; pinned {_ids(t.pinned)}; "
               f"eigenvalues {eig} in [{lo:g}, {hi:g}] {cover}{gamma}")
        if t.isolated or t.lost:
            out += f"; isolated {_ids(t.isolated)}; lost {_ids(t.lost)}"
        return out

    def event_lines(self) -> list[str]:
        return [f"t={e.t_s:.1f} {e.kind}" + (f" sysid {e.sysid}" if e.sysid is not None else "")
                + f" epoch {e.epoch}: {e.reason}" for e in self.events]


HEADER = ["sysid", "role", "mode", "armed", "status", "link", "age_s", "err_x_m", "err_z_m", "rate_hz"]
RICH_HEADER = ["id", "role", "mode", "arm", "status", "link", "age s", "err x m", "err z m", "Hz"]


def _ids(ids: list[int]) -> str:
    return ",".join(map(str, ids)) or "none"


def render_plain(model: WatchModel, source: str = "") -> str:
    """A fixed-width text snapshot (what a pipe or a test reads)."""
    rows = [HEADER, *model.vehicle_rows()]
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER))]
    lines = [f"formation {model.formation_id} via {source}: {len(model.sysids())} vehicles, "
             f"{model.received} samples ({model.undecodable} undecodable)"]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines += [model.ace_line(), model.topology_line(), f"events (last {model.max_events}):"]
    lines += [f"  {e}" for e in model.event_lines()] or ["  none"]
    lines += identity_lines(model)
    if model.last_problem:
        lines.append(f"last undecodable: {model.last_problem}")
    return "\n".join(lines)


def render_rich(model: WatchModel, source: str = "") -> Any:
    """The same picture as a rich renderable (table + lines)."""
    from rich import box
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    table = Table(title=f"formation {model.formation_id} via {source}", expand=False, box=box.SIMPLE_HEAD,
                  padding=(0, 1, 0, 0), pad_edge=False)
    for h in RICH_HEADER:  # short headers: the table fits 80 columns
        table.add_column(h, no_wrap=True,
                         justify="left" if h in ("role", "mode", "status", "link") else "right")
    for row in model.vehicle_rows():
        style = "red" if row[5] == "DOWN" or row[4] in ("LOST", "ISOLATED") else None
        table.add_row(*row, style=style)
    events = Table(title=f"last {model.max_events} events", expand=False, show_header=False)
    events.add_column("event")
    for line in model.event_lines() or ["none"]:
        events.add_row(line)
    foot = Text(f"{model.received} samples, {model.undecodable} undecodable", style="dim")
    ident = [Text(line, style="bold red" if model.forged else "dim") for line in identity_lines(model)]
    return Group(table, Text(model.ace_line()), Text(model.topology_line()), events, *ident, foot)


def identity_lines(model: WatchModel) -> list[str]:
    """Whether the samples are verified, and the forged ones (not shown as genuine)."""
    if model.service_key is None:
        return ["identity: NOT VERIFIED (no credentials: any session could have published this)"]
    lines = [f"identity: verified with the service key; {model.forged} forged sample(s) rejected"]
    lines += [f"  {f}" for f in model.forged_samples]
    return lines


@contextlib.contextmanager
def _signals_set(stop: threading.Event) -> Iterator[None]:
    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def run_watch(*, formation_id: str, connect: str, duration_s: float | None = None, interval_s: float = 1.0,
              mode: str = "client", allow_remote: bool = False, max_events: int = 8,
              out: IO[str] | None = None, tty: bool | None = None,
              credentials: auth.Credentials | None = None, role: str | None = None) -> int:
    """Subscribe to ``formation/<id>/**`` via ``connect`` and show it until Ctrl-C/SIGTERM or
    ``duration_s``. 0 on a clean end, 1 when it never connected. ``credentials``: authenticate as
    ``role`` (default watch) and verify every sample; None: neither."""
    import zenoh

    from gcs.bus.settings import SessionSettings
    from gcs.bus.zutil import first_line, zenoh_config

    out = out or sys.stdout
    tty = out.isatty() if tty is None else tty
    settings = SessionSettings(mode=mode, listen=[], connect=(connect,), allow_remote=allow_remote)
    entries = settings.entries()
    if credentials is not None:
        entries.update(auth.client_entries(credentials, role or auth.role_for(credentials, None)))
    model = WatchModel(keys.validate_formation_id(formation_id), max_events=max_events,
                       service_key=credentials.service_key if credentials is not None else None)
    inbox: queue.Queue[tuple[str, bytes, bytes | None]] = queue.Queue(maxsize=100_000)
    stop = threading.Event()
    end = None if duration_s is None else time.monotonic() + duration_s

    def on_sample(sample: zenoh.Sample) -> None:  # zenoh thread: hand off, never block
        with contextlib.suppress(queue.Full):
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            inbox.put_nowait((str(sample.key_expr), sample.payload.to_bytes(), att))

    def done() -> bool:
        return stop.is_set() or (end is not None and time.monotonic() >= end)

    session = sub = None
    try:
        with _signals_set(stop):
            warned = False
            while session is None and not done():
                try:
                    session = zenoh.open(zenoh_config(entries))
                except zenoh.ZError as exc:
                    if not warned:
                        print(f"gcs watch: waiting for {connect} ({first_line(exc)})", file=sys.stderr,
                              flush=True)
                        warned = True
                    stop.wait(0.5)
            if session is None:
                if stop.is_set():
                    return 0
                print(f"gcs watch: error: could not connect to {connect}", file=sys.stderr, flush=True)
                return 1
            sub = session.declare_subscriber(keys.everything(formation_id), on_sample)
            print(f"gcs watch: subscribed to {keys.everything(formation_id)} via {connect}", file=out,
                  flush=True)
            _show(model, inbox, connect, interval_s, done, out, tty)
    except KeyboardInterrupt:
        pass
    finally:
        try:
            if sub is not None:
                sub.undeclare()
        finally:
            if session is not None:
                session.close()
    return 0


Inbox = queue.Queue[tuple[str, bytes, bytes | None]]


def _drain(model: WatchModel, inbox: Inbox) -> None:
    while True:
        try:
            key, payload, att = inbox.get_nowait()
        except queue.Empty:
            return
        model.apply(key, payload, att)


def _show(model: WatchModel, inbox: Inbox, source: str, interval_s: float,
          done: Any, out: IO[str], tty: bool) -> None:
    if tty:
        from rich.console import Console
        from rich.live import Live

        with Live(render_rich(model, source), console=Console(file=out), refresh_per_second=4,
                  transient=False) as live:
            while not done():
                time.sleep(0.1)
                _drain(model, inbox)
                live.update(render_rich(model, source))
        return
    next_print = time.monotonic() + interval_s
    try:
        while not done():
            time.sleep(min(0.1, max(0.0, next_print - time.monotonic())))
            _drain(model, inbox)
            if time.monotonic() >= next_print:
                print(render_plain(model, source) + "\n---", file=out, flush=True)
                next_print += interval_s
    finally:
        _drain(model, inbox)
        with contextlib.suppress(OSError, ValueError):
            print(render_plain(model, source) + "\n---", file=out, flush=True)
