"""The live service on Eclipse Zenoh: telemetry and every decision out, operator commands and drills in.

:class:`BusBridge` is a tick hook, a decision sink and a link sink of :class:`LiveService`; it never
blocks the tick (the bus queues; its own threads talk to zenoh) and the service keeps flying when
Zenoh is down or the router goes away (the bus reconnects by itself).

Out (keys of :mod:`protocol.keys`): ``state/<sysid>`` at ``bus.state_hz``; ``ace`` at ``bus.ace_hz`` and
with every decision; ``link/<sysid>`` at ``bus.link_hz`` and on every up/lost change; ``topology`` on
every change of the applied graph and every ``bus.topology_period_s``; ``event`` for every security
decision and every service-level event (start/stop, vehicles acquired, drills, commands, the bus
itself), each also appended to the JSONL event log -- before it is published, so a decision taken
while Zenoh is down is still on disk. ``config`` answers with the service's configuration.

In (``cmd/<verb>``, decoded and validated by the bus; here the checks that need the formation):
``set_topology``, ``isolate``, ``rejoin`` go through the security schema (so they are decisions with
events like any other), ``drill`` is scheduled as the vehicles' ``SIM_*`` writes
(:mod:`gcs.service.drills`). A command that cannot be carried out is answered with an error and
changes nothing.

The command plane (:func:`open_bus`): credentials are loaded, or created on the first start
(:mod:`gcs.bus.auth`), zenoh enforces the roles, the bus rate-limits each role and signs what it
publishes; a listen endpoint that is taken stops the start (:class:`gcs.bus.BusStartError`). Refused
commands (undecodable, rate-limited, refused here) become one ``command_rejected`` event per
``bus.refused_summary_s`` with their counts, not one event each. Drills: not on the leader unless
``force``; at most ``bus.max_scheduled_drills`` steps wait for their time; ``clear`` cancels the
vehicle's waiting steps before it restores the vehicle.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from gcs.control.topology import Topology, TopologyError
from gcs.eventlog import EventLog
from gcs.security import Decision, DecisionKind, SecurityCommandError
from gcs.service import bus_messages as bm
from gcs.service.drills import DrillStep, drill_steps, fault_writes
from gcs.service.formation_loop import TickSnapshot
from protocol.commands import (
    ClearDrill,
    Command,
    CommandReply,
    DrillCmd,
    FaultDrill,
    IsolateCmd,
    LinkLossDrill,
    RejoinCmd,
    SetTopologyCmd,
)
from protocol.messages import ConfigMsg, EventMsg

if TYPE_CHECKING:
    from gcs.bus import Bus
    from gcs.service.config import ServeConfig
    from gcs.service.runner import LiveService

__all__ = ["BusBridge", "LinkLossRecord", "open_bus"]

log = logging.getLogger("gcs.service.bus")


def open_bus(cfg: ServeConfig, event_log: EventLog | None) -> Bus:
    """The service's :class:`gcs.bus.Bus` for ``cfg``: credentials loaded or created (``bus.auth``),
    rate limits, the refusal summary, and the rule that a taken listen endpoint stops the start.
    AuthError when the credentials cannot be read or written."""
    from gcs.bus import Bus, auth

    bc = cfg.bus
    creds = None
    created = False
    if bc.auth:
        creds, created = auth.ensure(bc.credentials_dir)
    bus = Bus(cfg.formation_id, listen=bc.listen_endpoints(), connect=bc.connect, mode=bc.mode,
              allow_remote=cfg.link.allow_remote, event_log=event_log, credentials=creds,
              require_listen=True, command_limits=bc.command_limits(),
              refused_summary_s=bc.refused_summary_s)
    bus.credentials_created = created
    return bus


@dataclass
class LinkLossRecord:
    """One link loss, service times in s: the vehicle's last frame before it went silent (the cut), the
    link layer's verdict, and the tick that installed the rewired graph."""

    sysid: int
    cut_at_s: float | None
    detected_at_s: float
    topology_at_s: float | None = None
    restored_at_s: float | None = None
    drill: bool = False

    @property
    def latency_s(self) -> float | None:
        if self.topology_at_s is None or self.cut_at_s is None:
            return None
        return self.topology_at_s - self.cut_at_s

    def to_dict(self) -> dict[str, Any]:
        return {"sysid": self.sysid, "cut_at_s": self.cut_at_s, "detected_at_s": self.detected_at_s,
                "topology_at_s": self.topology_at_s, "latency_s": self.latency_s,
                "restored_at_s": self.restored_at_s, "drill": self.drill}


@dataclass
class _Rates:
    every_state: int
    every_ace: int
    every_link: int
    every_topology: int
    next_topology_k: int = 0
    epoch_sent: int = -1
    link_up: dict[int, bool] = field(default_factory=dict)


class BusBridge:
    """See the module docstring. ``bus`` None: no Zenoh (``--no-zenoh``), the event log only."""

    def __init__(self, service: LiveService, bus: Bus | None, event_log: EventLog | None, *,
                 wall_clock: Callable[[], float], max_events: int = 10_000) -> None:
        self.svc = service
        self.bus = bus
        self.event_log = event_log
        self.wall_clock = wall_clock
        self.formation_id = service.cfg.formation_id
        bc = service.cfg.bus
        rate = service.cfg.control.rate_hz
        self._rates = _Rates(every_state=max(1, round(rate / bc.state_hz)),
                             every_ace=max(1, round(rate / bc.ace_hz)),
                             every_link=max(1, round(rate / bc.link_hz)),
                             every_topology=max(1, round(rate * bc.topology_period_s)))
        self.events: deque[EventMsg] = deque(maxlen=max_events)
        self.link_losses: list[LinkLossRecord] = []
        self._drill_cuts: dict[int, float] = {}  # sysid -> service time the timed cut was acknowledged
        #: (t_s, ACE over every vehicle, ACE over the vehicles in the graph (the schema's)) at ace_hz
        self.ace_timeline: list[tuple[float, float, float | None]] = []
        self.log_errors = 0
        self.errors: dict[str, int] = {}  # publishing errors by callback (see _guard)
        self._scheduled: dict[int, set[asyncio.Task[Any]]] = {}  # sysid -> drill steps not yet done
        self.max_scheduled_drills = service.cfg.bus.max_scheduled_drills

    # ------------------------------------------------------------------------------ life cycle
    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        if self.bus is not None:
            creds = self.bus.credentials
            if creds is not None:
                how = "created" if self.bus.credentials_created else "read"
                self.svc.say(f"gcs: zenoh credentials {how}: {creds.path} (roles watch, operate, drill)")
            self.bus.start(loop, self.on_command, self._on_connectivity)  # BusStartError: endpoint taken
            self.bus.set_config(ConfigMsg(config=self.svc.cfg.model_dump(mode="json")))
        self.service_event("service_started", f"gcs serve: formation {self.formation_id!r}, vehicles "
                           f"{self.svc.cfg.fleet.sysids}, leader {self.svc.cfg.fleet.leader}")

    def close(self) -> None:
        """Last event, then the bus (undeclare, flush, close) and the log; idempotent."""
        try:
            if not getattr(self, "_closed", False):
                self._closed = True
                self._summarise_refusals(flush=True)
                self.service_event("service_stopped", f"gcs serve stopped after {self.svc.stats.ticks} ticks")
        finally:
            try:
                if self.bus is not None:
                    self.bus.close()
            finally:
                if self.event_log is not None:
                    self.event_log.close()

    def _on_connectivity(self, connected: bool) -> None:
        if getattr(self, "_closed", False):  # a reconnect racing the shutdown: service_stopped stays last
            return
        kind = "bus_connected" if connected else "bus_disconnected"
        self.service_event(kind, "zenoh session " + ("connected" if connected else "lost its router/peers"))

    # -------------------------------------------------------------------------------- outputs
    def _publish_event(self, ev: EventMsg) -> None:
        self.events.append(ev)
        if self.bus is not None:
            self.bus.publish_event(ev)  # the bus appends it to the event log first
        elif self.event_log is not None:
            try:
                self.event_log.write(ev)
            except (OSError, ValueError) as exc:
                self.log_errors += 1
                log.error("event log: %s", exc)

    def _now_s(self) -> float:
        return self.svc.service_time_s()

    def service_event(self, kind: str, reason: str, sysid: int | None = None, **detail: Any) -> EventMsg:
        ev = bm.service_event(kind, self._now_s(), self.wall_clock(), reason, epoch=self._epoch(),
                              sysid=sysid, **detail)
        self._publish_event(ev)
        return ev

    def _epoch(self) -> int:
        sec = self.svc.security
        return sec.schema.epoch if sec is not None else 0

    def on_tick(self, snap: TickSnapshot) -> None:
        """Tick hook: telemetry at its rates (never raises: see :meth:`_guard`)."""
        self._guard("tick", self._on_tick, snap)

    def _summarise_refusals(self, flush: bool = False) -> None:
        if self.bus is None:
            return
        summary = self.bus.refusals.due(self.svc.clock(), flush=flush)
        if summary is not None:
            self.service_event("command_rejected", summary.text(), count=summary.count,
                               by_verb_json=json.dumps(summary.by_verb, sort_keys=True),
                               by_reason_json=json.dumps(summary.by_reason, sort_keys=True)[:2000],
                               over_s=round(summary.until_s - summary.since_s, 3))

    def _on_tick(self, snap: TickSnapshot) -> None:
        r = self._rates
        k = snap.k
        bus = self.bus
        self._summarise_refusals()
        if k % r.every_ace == 0:
            sec = self.svc.security
            graph_ace = sec.schema.ace if sec is not None else None
            self.ace_timeline.append((snap.t_s, float(snap.ace), graph_ace))
        if bus is None:
            return
        if k % r.every_state == 0:
            for msg in bm.state_msgs(self.formation_id, snap, self.wall_clock()):
                bus.publish_state(msg)
        if k % r.every_ace == 0:
            self._publish_ace(snap)
        if k % r.every_link == 0:
            for sysid in self.svc.cfg.fleet.sysids:
                self._publish_link(sysid)
        if self._epoch() != r.epoch_sent or k >= r.next_topology_k:
            self.publish_topology(snap.t_s)
            r.next_topology_k = k + r.every_topology

    def _publish_ace(self, snap: TickSnapshot) -> None:
        if self.bus is not None:
            sec = self.svc.cfg.security
            self.bus.publish_ace(bm.ace_msg(snap, sec.ace_window_s, sec.ace_threshold))

    def _publish_link(self, sysid: int) -> None:
        if self.bus is None:
            return
        view = self.svc.link.views[sysid]
        now = self.svc.clock()
        self.bus.publish_link(bm.link_msg(
            sysid, up=view.liveness.up, age_s=view.liveness.age_s(now), rate_hz=view.quality.rate_hz(now),
            loss_fraction=view.quality.loss_fraction, address=view.addr))

    def publish_topology(self, t_s: float) -> None:
        r = self._rates
        r.epoch_sent = self._epoch()
        if self.bus is None:
            return
        svc = self.svc
        followers = svc.cfg.fleet.followers
        sec = svc.security
        top = svc.loop.topology
        if sec is not None:
            s = sec.schema
            lost = [f for f in followers if s.status(f).value == "lost"]  # Status values are lower case
            iso = [f for f in followers if s.status(f).value in ("isolated", "parked")]
            eig, interval, covered = s.eigenvalues, s.interval, s.covered
        else:
            from gcs.security import covered as covers

            lost, iso = [], [followers[k - 1] for k in sorted(top.isolated)]
            eig = tuple(float(e) for e in top.eigenvalues())
            interval = svc.loop.design.lambda_interval
            covered = covers(eig, interval)
        self.bus.publish_topology(bm.topology_msg(
            t_s, r.epoch_sent, top, followers, lost=lost, isolated=iso, eigenvalues=eig,
            interval=(float(interval[0]), float(interval[1])), covered=covered,
            gamma=float(svc.loop.design.gamma)))

    # ---------------------------------------------------------------------- service callbacks
    def on_decision(self, d: Decision) -> None:
        """Every decision of the schema (tick, operator, gain): an event, the topology, the ACE."""
        self._guard("decision", self._on_decision, d)

    def _on_decision(self, d: Decision) -> None:
        now = self._now_s()
        self._publish_event(bm.decision_event(d, self.wall_clock()))
        if d.kind == DecisionKind.LINK_LOST and d.sysid is not None:
            rec = next((r for r in reversed(self.link_losses)
                        if r.sysid == d.sysid and r.topology_at_s is None), None)
            if rec is not None:
                rec.topology_at_s = now
        if d.changed:
            self.publish_topology(d.t_s)
        snap = self.svc.last_snapshot
        if snap is not None:
            self._publish_ace(snap)

    def on_link(self, sysid: int, state: str, t_mono_s: float) -> None:
        """The link layer's up/lost verdict for ``sysid`` (clock time ``t_mono_s``)."""
        self._guard("link", self._on_link, sysid, state, t_mono_s)

    def _guard(self, what: str, fn: Callable[..., None], *args: Any) -> None:
        """Publishing must never take the flight down: an error here is logged (once per kind) and
        counted in :attr:`errors`, and the tick goes on."""
        try:
            fn(*args)
        except Exception as exc:
            self.errors[what] = self.errors.get(what, 0) + 1
            if self.errors[what] == 1:
                log.exception("bus bridge: %s failed (%s); the service keeps flying", what, exc)

    def _on_link(self, sysid: int, state: str, t_mono_s: float) -> None:
        svc = self.svc
        if state == "lost":
            lv = svc.link.views[sysid].liveness
            last = svc.service_time_s(lv.last_s) if lv.last_s is not None else None
            drill_cut = self._drill_cuts.pop(sysid, None)
            # the cut is the vehicle's last frame; a drill's acknowledged write is the earliest it can be
            cut = last if drill_cut is None or last is None else max(last, drill_cut)
            self.link_losses.append(LinkLossRecord(sysid, cut, svc.service_time_s(t_mono_s),
                                                   drill=drill_cut is not None))
            self.service_event("vehicle_lost", f"vehicle {sysid}: no valid message for "
                               f"{lv.timeout_s:.3f} s", sysid=sysid, last_frame_s=last,
                               limit_s=round(lv.timeout_s, 4))
        else:
            for rec in reversed(self.link_losses):
                if rec.sysid == sysid and rec.restored_at_s is None:
                    rec.restored_at_s = svc.service_time_s(t_mono_s)
                    break
        self._publish_link(sysid)

    # -------------------------------------------------------------------------------- commands
    def on_command(self, cmd: Command) -> CommandReply:
        """Runs on the service loop (the bus hands the command over); never raises."""
        try:
            reply = self._execute(cmd)
        except (SecurityCommandError, TopologyError, ValueError) as exc:
            reply = CommandReply.failure(cmd.cmd, str(exc))
        except Exception as exc:  # a bug must not take the bus thread's reply with it
            log.exception("command %s failed", cmd.cmd)
            reply = CommandReply.failure(cmd.cmd, f"internal error: {exc!r}")
        if reply.ok:
            self.service_event("command_applied", f"{cmd.cmd}: ok", detail_json=cmd.to_json().decode())
        # a refused command is counted by the bus when it sends the error reply (one summary event
        # per interval: a flood of refused commands must not become a flood of events)
        return reply

    def _execute(self, cmd: Command) -> CommandReply:
        svc = self.svc
        if isinstance(cmd, DrillCmd):
            return self._drill(cmd)
        if svc.loop.last_t_s is None:
            return CommandReply.failure(cmd.cmd, "the formation has not started yet")
        sec = svc.security
        t = float(svc.loop.last_t_s)
        followers = svc.cfg.fleet.followers
        if isinstance(cmd, SetTopologyCmd):
            target: Topology | str
            if cmd.preset is not None:
                target = cmd.preset
            else:
                node = {s: k + 1 for k, s in enumerate(followers)}
                named = {s for e in (cmd.edges or []) for s in e} | set(cmd.pinned or [])
                bad = sorted(named - set(node))  # (a | b) - c: `a | b - c` would subtract from b only
                if bad:
                    return CommandReply.failure(cmd.cmd, f"sysids {bad} are not followers of this "
                                                f"formation (followers {followers})")
                target = Topology(len(followers), tuple((node[a], node[b]) for a, b in cmd.edges or []),
                                  tuple(node[p] for p in cmd.pinned or []), name=cmd.name or "operator")
                target.validate()
            if sec is None:
                if isinstance(target, str):
                    from gcs.control import topology as topo

                    target = topo.preset(target, len(followers))
                svc.loop.set_topology(target)
                self.publish_topology(t)
                return CommandReply.success(cmd.cmd, topology=target.name)
            d = sec.set_topology(t, target)
            return CommandReply.success(cmd.cmd, epoch=d.epoch, eigenvalues=list(d.eigenvalues),
                                        covered=d.covered)
        if isinstance(cmd, IsolateCmd | RejoinCmd):
            if cmd.sysid not in followers:
                return CommandReply.failure(cmd.cmd, f"sysid {cmd.sysid} is not a follower of this "
                                            f"formation (followers {followers})")
            if sec is None:
                return CommandReply.failure(cmd.cmd, "the security schema is off (security.enabled = "
                                            "false or a scenario drives the graph)")
            d = sec.isolate(t, cmd.sysid) if isinstance(cmd, IsolateCmd) else sec.rejoin(t, cmd.sysid)
            return CommandReply.success(cmd.cmd, epoch=d.epoch, status=sec.schema.status(cmd.sysid).value)
        return CommandReply.failure(getattr(cmd, "cmd", None), f"unknown command {type(cmd).__name__}")

    # ---------------------------------------------------------------------------------- drills
    @property
    def scheduled_drills(self) -> int:
        """Drill steps (and timed-cut end notes) that have not run yet."""
        return sum(len(ts) for ts in self._scheduled.values())

    def _cancel_scheduled(self, sysid: int) -> int:
        tasks = self._scheduled.pop(sysid, set())
        for task in tasks:
            task.cancel()
        return len(tasks)

    def _drill(self, cmd: DrillCmd) -> CommandReply:
        d = cmd.drill
        svc = self.svc
        if d.sysid not in svc.cfg.fleet.sysids:
            return CommandReply.failure(cmd.cmd, f"vehicle {d.sysid} is not in this fleet "
                                        f"(sysids {svc.cfg.fleet.sysids})")
        if d.sysid == svc.cfg.fleet.leader and not isinstance(d, ClearDrill) and not cmd.force:
            return CommandReply.failure(cmd.cmd, f"vehicle {d.sysid} is the leader: a drill on it takes "
                                        "the whole formation with it; send it with force (--force)")
        view = svc.link.views[d.sysid]
        if not view.liveness.up and not isinstance(d, ClearDrill):
            return CommandReply.failure(cmd.cmd, f"vehicle {d.sysid}'s link is down: a drill is set over "
                                        "its link")
        steps = drill_steps(d)
        cancelled = self._cancel_scheduled(d.sysid) if isinstance(d, ClearDrill) else 0
        if self.scheduled_drills + len(steps) > self.max_scheduled_drills:
            return CommandReply.failure(cmd.cmd, f"{self.scheduled_drills} drill steps are already "
                                        f"scheduled (at most {self.max_scheduled_drills}): wait for them "
                                        "or clear a vehicle")
        now = self._now_s()
        for st in steps:
            svc.spawn(self._run_step(st, d, now))
        extra = {"cancelled_steps": cancelled} if isinstance(d, ClearDrill) else {}
        return CommandReply.success(cmd.cmd, kind=d.kind, sysid=d.sysid, accepted_at_s=now,
                                    steps=[{"at_s": now + s.delay_s, "label": s.label,
                                            "writes": [list(w) for w in s.writes]} for s in steps], **extra)

    def _register(self, sysid: int) -> asyncio.Task[Any] | None:
        """Count the running coroutine among ``sysid``'s scheduled steps (so clear can cancel it)."""
        task = asyncio.current_task()
        if task is not None:
            self._scheduled.setdefault(sysid, set()).add(task)
        return task

    def _unregister(self, sysid: int, task: asyncio.Task[Any] | None) -> None:
        tasks = self._scheduled.get(sysid)
        if tasks is not None and task is not None:
            tasks.discard(task)
            if not tasks:
                self._scheduled.pop(sysid, None)

    async def _run_step(self, st: DrillStep, d: Any, accepted_s: float) -> None:
        if isinstance(d, ClearDrill):
            await self._step(st, d, accepted_s)
            return
        task = self._register(st.sysid)
        try:
            await asyncio.sleep(max(0.0, accepted_s + st.delay_s - self._now_s()))
        finally:
            self._unregister(st.sysid, task)
        await self._step(st, d, accepted_s)

    async def _step(self, st: DrillStep, d: Any, accepted_s: float) -> None:
        svc = self.svc
        writes = list(st.writes)
        if st.phase_origin and isinstance(d, FaultDrill):
            writes = fault_writes(d, svc.vehicle_time_s(st.sysid))
        ok, err = await svc.write_params(st.sysid, writes)
        t = self._now_s()
        if not ok:
            self.service_event("drill_ended", f"drill {st.label} on vehicle {st.sysid} failed: {err}",
                               sysid=st.sysid, label=st.label, ok=False)
            return
        if isinstance(d, LinkLossDrill):
            self._drill_cuts[st.sysid] = t
            self.service_event("drill_started", f"link-loss drill: vehicle {st.sysid} silent for "
                               f"{d.duration_s:g} s (SIM_LINK_CUT_S)", sysid=st.sysid, label=st.label,
                               duration_s=d.duration_s)
            svc.spawn(self._drill_end_note(st.sysid, t + d.duration_s, "link_loss"))
        elif st.label in ("fault", "clear"):
            kind = "drill_started" if st.label == "fault" else "drill_ended"
            self.service_event(kind, f"{st.label} drill on vehicle {st.sysid}: "
                               + ", ".join(f"{n}={v:g}" for n, v in writes), sysid=st.sysid, label=st.label)
        else:
            self.service_event("drill_ended", f"fault drill on vehicle {st.sysid} over: faults cleared",
                               sysid=st.sysid, label=st.label)

    async def _drill_end_note(self, sysid: int, at_s: float, label: str) -> None:
        task = self._register(sysid)
        try:
            await asyncio.sleep(max(0.0, at_s - self._now_s()))
        finally:
            self._unregister(sysid, task)
        self.service_event("drill_ended", f"link-loss drill on vehicle {sysid}: the timed cut is over",
                           sysid=sysid, label=label)
