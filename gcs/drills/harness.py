"""Fly one drill outside-in: a fresh ``vehicle-sim`` fleet and ``gcs serve`` as subprocesses.

Per drill, in its own folder: ``gcs serve`` (``python -m gcs.cli serve``) listening on an ephemeral
UDP port (read back from its start-up line), forwarding the fleet to a UDP socket this harness bound
on port 0 (the MAVLink tool's seat), its Zenoh peer on a free ``tcp/127.0.0.1:PORT``, its event log
and tlog in the folder; then ``vehicle-sim`` streaming to it with an ephemeral control port. Both are
bounded by their own ``--duration`` and stopped with SIGINT (SIGKILL after a timeout) in ``finally``;
a process stopped by a stall drill gets SIGCONT first.

What is seen is what an operator sees: positions and modes from the forwarding port
(LOCAL_POSITION_NED, HEARTBEAT custom_mode, decoded with pymavlink as a codec), slots, statuses,
topologies and decisions from Zenoh (``state/*``, ``topology``, ``event``), the JSONL event log as a
cross-check. What is done is what an operator does: the fleet's control port (``cut``, ``restore``,
``set``, ``push``), SIGSTOP/SIGCONT, DO_SET_MODE through the forwarding port (sysid 254, as MAVProxy),
``gcs cmd`` through :mod:`gcs.bus.client`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.demo import _free_tcp_port
from gcs.drills.matrix import COMMAND_ACTIONS, Drill
from gcs.drills.measure import CommandSent, Recording, Verdict, evaluate_all
from gcs.drills.observer import OPERATOR_SYSID, Observer, forward_reader
from gcs.drills.procs import HarnessError, Proc, checked, control, env, free_udp_socket
from gcs.service.harness import last_line
from protocol import ardupilot
from protocol import mavlink as mav

__all__ = ["DrillResult", "HarnessError", "fly_drill"]

FORMATION_ID = "drills"
_START_TIMEOUT_S = 30.0
_EVAL_PERIOD_S = 0.25
_LISTEN_RE = re.compile(r"listening udp [0-9.]+:(\d+)")
_CONTROL_RE = re.compile(r"^control: udp 127\.0\.0\.1:(\d+)")



@dataclass
class DrillResult:
    """One drill flown (or not): verdicts, the recording, timings, cross-checks."""

    name: str
    description: str
    passed: bool
    verdicts: list[Verdict]
    recording: Recording
    error: str | None = None
    settle_s: float | None = None
    timings: dict[str, float] = field(default_factory=dict)
    actions: list[dict[str, Any]] = field(default_factory=list)
    crosscheck: dict[str, Any] = field(default_factory=dict)
    load_avg: dict[str, list[float]] = field(default_factory=dict)
    window_s: tuple[float, float] = (0.0, 0.0)
    out_dir: str = ""


def fly_drill(drill: Drill, out: Path, *, say: Callable[[str], None] = print,
              clock: Callable[[], float] = time.monotonic) -> DrillResult:
    """Fly ``drill`` (resolved: defaults filled in) in a fresh formation, its files in ``out``.

    KeyboardInterrupt propagates after the processes are stopped."""
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("events.jsonl",):
        (out / stale).unlink(missing_ok=True)
    for old in out.glob("*.tlog"):
        old.unlink()
    load0 = list(os.getloadavg())
    t_start = clock()
    horizon = float(drill.horizon_s or 30.0)
    settle_timeout = float(drill.settle_timeout_s or 40.0)
    obs = Observer(drill, clock)
    fwd = free_udp_socket()
    stop = threading.Event()
    reader = threading.Thread(target=forward_reader, args=(fwd, obs, stop), name="forward", daemon=True)
    reader.start()
    endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
    life_s = settle_timeout + horizon + 30.0  # the processes end by themselves even if we cannot stop them
    serve: Proc | None = None
    fleet: Proc | None = None
    session: Any = None
    pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="cmd")
    futures: list[tuple[float, str, Future[Any]]] = []
    commands: list[CommandSent] = []
    actions_log: list[dict[str, Any]] = []
    timings: dict[str, float] = {}
    t0: float | None = None
    t_end = clock()
    error: str | None = None
    settle_s: float | None = None
    verdicts: list[Verdict] = []
    try:
        serve = Proc("serve", [sys.executable, "-m", "gcs.cli", "serve", "--listen", "127.0.0.1:0",
                                "--forward", f"127.0.0.1:{fwd.getsockname()[1]}",
                                "--zenoh-listen", endpoint, "--formation-id", FORMATION_ID,
                                "--event-log", str(out / "events.jsonl"), "--tlog-dir", str(out),
                                "--credentials", str(out / "credentials"),
                                "--duration", f"{life_s:g}", *(drill.serve_args or [])], out, env())
        port = int(serve.wait_for(_LISTEN_RE, _START_TIMEOUT_S).group(1))
        fleet = Proc("fleet", [sys.executable, "-m", "vehicle_sim.cli", "--count", str(len(drill.sysids)),
                                "--base-port", "0", "--out", f"127.0.0.1:{port}", "--control-port", "0",
                                "--duration", f"{life_s + 30.0:g}"], out, env())
        control_port = int(fleet.wait_for(_CONTROL_RE, _START_TIMEOUT_S).group(1))
        session = _open_session(endpoint, obs, out / "credentials")
        obs.bus_wall_s = (time.time(), math.inf)
        timings["start_s"] = clock() - t_start
        # settle: every follower within settle_m of its slot for settle_hold_s
        t_settle0 = clock()
        held_from: float | None = None
        while True:
            now = clock()
            if serve.proc.poll() is not None:
                raise HarnessError(f"gcs serve stopped while settling: {last_line(serve.err_path)}")
            if obs.worst_now(now) <= float(drill.settle_m or 3.0):
                held_from = now if held_from is None else held_from
                if now - held_from >= float(drill.settle_hold_s or 0.0):
                    break
            else:
                held_from = None
            if now - t_settle0 > settle_timeout:
                worst = obs.worst_now(now)
                raise HarnessError(f"the formation did not settle within {settle_timeout:g} s (every "
                                   f"vehicle GUIDED and active, followers within {drill.settle_m:g} m; "
                                   f"now {obs.unsettled()}"
                                   + (f", worst follower error {worst:.1f} m)" if math.isfinite(worst)
                                      else ")"))
            time.sleep(0.05)
        settle_s = clock() - t_settle0
        say(f"[drills] {drill.name}: settled in {settle_s:.1f} s, flying the drill")
        t0 = clock()
        plan = sorted(((a.at_s, i, a) for i, a in enumerate(drill.actions)), key=lambda x: (x[0], x[1]))
        resume: list[tuple[float, Proc]] = []
        last_eval = -math.inf
        while True:
            now = clock()
            rel = now - t0
            while plan and plan[0][0] <= rel:
                _, i, a = plan.pop(0)
                entry: dict[str, Any] = {"index": i, "do": a.do, "at_s": a.at_s, "t_s": rel}
                try:
                    entry["result"] = _act(a, control_port, serve, fleet, fwd, obs, endpoint, pool, futures,
                                           rel, resume, now, out / "credentials")
                except HarnessError as exc:
                    entry["result"] = f"error {exc}"
                    actions_log.append(entry)
                    raise
                actions_log.append(entry)
            for item in list(resume):
                if now >= item[0]:
                    item[1].signal(signal.SIGCONT)
                    item[1].stopped = False
                    resume.remove(item)
                    actions_log.append({"do": "sigcont", "process": item[1].name, "t_s": now - t0})
            for tsent, label, fut in list(futures):
                if fut.done():
                    futures.remove((tsent, label, fut))
                    commands.append(_reply(tsent, label, fut))
            for p in (serve, fleet):
                if p.proc.poll() is not None:
                    raise HarnessError(f"{p.name} stopped during the drill: "
                                       f"{last_line(p.err_path) or p.proc.returncode}")
            if now - last_eval >= _EVAL_PERIOD_S and not plan and not resume:
                last_eval = now
                rec = obs.recording(t0, now, commands, len(futures))
                verdicts = evaluate_all(drill, rec, rel)
                if all(v.passed is not None for v in verdicts):
                    break
            if rel >= horizon:
                break
            time.sleep(0.02)
        t_end = clock()
    except HarnessError as exc:
        error = str(exc)
        t_end = clock()
    finally:
        stop.set()
        for tsent, label, fut in futures:
            with contextlib.suppress(Exception):
                commands.append(_reply(tsent, label, fut if fut.done() else _wait(fut)))
        pool.shutdown(wait=False, cancel_futures=True)
        if session is not None:
            obs.bus_wall_s = (obs.bus_wall_s[0], time.time())
            with contextlib.suppress(Exception):
                session.close()
        codes: dict[str, int | None] = {}
        pids: dict[str, int] = {}
        for proc in (serve, fleet):  # the service first: the fleet's exit is no link loss to it
            if proc is not None:
                codes[proc.name] = proc.stop()
                pids[proc.name] = proc.proc.pid
        reader.join(1.0)
        fwd.close()
        timings["stop_s"] = clock() - t_end
    base = t0 if t0 is not None else t_end
    rec = obs.recording(base, t_end, commands, 0)
    if t0 is not None:
        verdicts = evaluate_all(drill, rec, t_end - t0, final=True)
    timings.update(observed_s=(t_end - t0) if t0 is not None else 0.0, wall_s=clock() - t_start)
    passed = error is None and bool(verdicts) and all(v.passed for v in verdicts)
    return DrillResult(
        name=drill.name, description=drill.description, passed=passed, verdicts=verdicts, recording=rec,
        error=error, settle_s=settle_s, timings=timings, actions=actions_log,
        crosscheck=dict(_crosscheck(out / "events.jsonl", obs, rec, codes), pids=pids),
        load_avg={"start": load0, "end": list(os.getloadavg())},
        window_s=(0.0, drill.last_action_s), out_dir=str(out))


def _wait(fut: Future[Any]) -> Future[Any]:
    with contextlib.suppress(Exception):
        fut.result(timeout=6.0)
    return fut


def _reply(tsent: float, label: str, fut: Future[Any]) -> CommandSent:
    try:
        r = fut.result(timeout=0)
    except Exception as exc:
        return CommandSent(tsent, label, False, f"{type(exc).__name__}: {exc}")
    return CommandSent(tsent, label, bool(r.ok), r.error)


def _open_session(endpoint: str, obs: Observer, credentials_dir: Path) -> Any:
    """A watch-role session on the drill's own ground station (its credentials, written by `gcs serve`
    into the drill's folder at start, as any tool of the same account would read them)."""
    import zenoh

    from gcs.bus import auth
    from gcs.bus.settings import SessionSettings
    from gcs.bus.zutil import zenoh_config
    from protocol import keys

    settings = SessionSettings(mode="client", connect=(endpoint,))
    entries = settings.entries()
    try:
        entries.update(auth.client_entries(auth.load(credentials_dir), "watch"))
    except auth.AuthError as exc:
        raise HarnessError(f"the ground station's credentials in {credentials_dir}: {exc}") from None
    deadline = time.monotonic() + _START_TIMEOUT_S
    while True:
        try:
            session = zenoh.open(zenoh_config(entries))
            break
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                raise HarnessError(f"cannot connect to the ground station's zenoh on {endpoint}: "
                                   f"{exc}") from None
            time.sleep(0.2)
    subs: list[tuple[str, Callable[[bytes], None]]] = [
        (keys.state_all(FORMATION_ID), obs.on_state), (keys.event(FORMATION_ID), obs.on_event),
        (keys.topology(FORMATION_ID), obs.on_topology)]
    for key, cb in subs:
        session.declare_subscriber(key, _handler(cb))
    return session


def _handler(cb: Callable[[bytes], None]) -> Callable[[Any], None]:
    def handle(sample: Any) -> None:
        cb(sample.payload.to_bytes())

    return handle


def _act(a: Any, control_port: int, serve: Proc, fleet: Proc, fwd: socket.socket, obs: Observer,
         endpoint: str, pool: ThreadPoolExecutor, futures: list[tuple[float, str, Future[Any]]], rel: float,
         resume: list[tuple[float, Proc]], now: float, credentials_dir: Path) -> str:
    """Carry out one action from outside; the control port's or signal's result as text."""
    do = a.do
    if do in ("cut", "restore"):
        return checked(control(control_port, f"{do} {a.sysid}"), do)
    if do == "set":
        return checked(control(control_port, f"set {a.sysid} {a.name} {a.value:g}"), do)
    if do == "push":
        return checked(control(control_port, f"push {a.sysid} {a.north_m:g} {a.east_m:g}"), do)
    if do == "fault":
        from protocol import sim_params
        from protocol.faults import ActuatorFault, FaultKind

        fault = ActuatorFault.failure() if a.failure else ActuatorFault(FaultKind.CONSTANT, (a.mu, a.mu))
        return "; ".join(checked(control(control_port, f"set {a.sysid} {n} {v:g}"), do)
                         for n, v in sim_params.fault_params(fault))
    if do == "stall":
        proc = serve if a.process == "gcs" else fleet
        proc.signal(signal.SIGSTOP)
        proc.stopped = True
        resume.append((now + a.duration_s, proc))
        return f"SIGSTOP {proc.name} (pid {proc.proc.pid}) for {a.duration_s:g} s"
    if do == "mode":
        if obs.tool_addr is None:
            raise HarnessError("no traffic on the forwarding port: cannot send the operator's mode change")
        codec = mav.make_codec(OPERATOR_SYSID, 190)
        mode = int(ardupilot.PlaneMode[a.mode])
        msg = codec.command_long_encode(a.sysid, mav.VEHICLE_COMPID, 176, 0,  # MAV_CMD_DO_SET_MODE
                                        1, mode, 0, 0, 0, 0, 0)  # base_mode: custom mode enabled
        fwd.sendto(msg.pack(codec), obs.tool_addr)
        return f"COMMAND_LONG DO_SET_MODE {a.mode} to {a.sysid} from sysid {OPERATOR_SYSID}"
    if do in COMMAND_ACTIONS:
        from gcs.bus.client import send_command
        from protocol.commands import IsolateCmd, RejoinCmd, SetTopologyCmd

        cmd: Any
        if do == "isolate":
            cmd, label = IsolateCmd(sysid=a.sysid), f"isolate {a.sysid}"
        elif do == "rejoin":
            cmd, label = RejoinCmd(sysid=a.sysid), f"rejoin {a.sysid}"
        else:
            cmd = SetTopologyCmd(edges=[tuple(e) for e in a.edges], pinned=list(a.pinned))
            label = "set-topology --edges " + ",".join(f"{x}-{y}" for x, y in a.edges) + \
                " --pinned " + ",".join(map(str, a.pinned))
        futures.append((rel, label, pool.submit(send_command, cmd, formation_id=FORMATION_ID,
                                                connect=endpoint, timeout_s=5.0,
                                                credentials_dir=str(credentials_dir))))
        return f"sent: gcs cmd {label}"
    raise HarnessError(f"unknown action {do!r}")  # pragma: no cover


def _crosscheck(log_path: Path, obs: Observer, rec: Recording,
                codes: dict[str, int | None]) -> dict[str, Any]:
    """Zenoh events against the JSONL event log, and the published error against the forwarding port's."""
    bus = {(str(d["kind"]), d.get("sysid"), round(float(d.get("t_s", 0.0)), 3)) for _, d in obs.events}
    lo, hi = obs.bus_wall_s
    logged: set[tuple[str, Any, float]] = set()
    log_while_subscribed: set[tuple[str, Any, float]] = set()
    bad_lines = 0
    try:
        for line in log_path.read_text(encoding="utf-8").splitlines():
            try:
                d = json.loads(line)
                key = (str(d["kind"]), d.get("sysid"), round(float(d.get("t_s", 0.0)), 3))
                logged.add(key)
                # 0.5 s margin: an event stamped just before the subscription was declared
                if lo + 0.5 <= float(d.get("unix_time_s", 0.0)) <= hi - 0.5:
                    log_while_subscribed.add(key)
            except (ValueError, KeyError, TypeError):
                bad_lines += 1
    except OSError:
        pass
    resid: list[float] = []
    for s, (t, err) in rec.errors.items():
        ts, es = rec.service_errors.get(s, (np.empty(0), np.empty(0)))
        if t.size and ts.size:
            k = np.clip(np.searchsorted(ts, t), 0, ts.size - 1)
            resid += np.abs(err - es[k]).tolist()
    r = np.asarray(resid)
    r = r[np.isfinite(r)]  # a published slot without a fresh forwarded position has no residual
    return {
        "events_on_bus": len(bus), "events_in_log": len(logged), "bad_log_lines": bad_lines,
        "in_log_not_on_bus": sorted(str(e) for e in log_while_subscribed - bus)[:20],
        "on_bus_not_in_log": sorted(str(e) for e in bus - logged)[:20],
        "error_residual_p50_m": float(np.percentile(r, 50)) if r.size else None,
        "error_residual_p95_m": float(np.percentile(r, 95)) if r.size else None,
        "forwarded_frames": obs.frames, "bad_payloads": obs.bad_payloads,
        "exit_codes": codes,
    }
