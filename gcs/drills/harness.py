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
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from gcs.demo import _free_tcp_port
from gcs.drills.matrix import COMMAND_ACTIONS, Drill
from gcs.drills.measure import CommandSent, DecisionSeen, Recording, Verdict, evaluate_all
from gcs.service.harness import REPO_ROOT, last_line
from protocol import ardupilot
from protocol import mavlink as mav

__all__ = ["DrillResult", "HarnessError", "fly_drill"]

FORMATION_ID = "drills"
OPERATOR_SYSID = 254  # an operator's MAVProxy beside the ground station (which is 255)
_START_TIMEOUT_S = 30.0
_STOP_TIMEOUT_S = 10.0
_FWD_STALE_S = 0.2  # a forwarded position older than this is not used against a slot
#: a follower's published slot is judged only while the service heard the leader this recently (5
#: telemetry periods at 50 Hz): an older leader sample is the stale leader plus the offset, not a slot
_LEADER_HEARD_S = 0.1
_EVAL_PERIOD_S = 0.25
_LISTEN_RE = re.compile(r"listening udp [0-9.]+:(\d+)")
_CONTROL_RE = re.compile(r"^control: udp 127\.0\.0\.1:(\d+)")


class HarnessError(RuntimeError):
    """The drill could not be flown (a process did not start, an action could not be carried out)."""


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


class _Proc:
    """A subprocess whose stdout is copied line by line to a file and kept for pattern waits."""

    def __init__(self, name: str, argv: list[str], out: Path, env: dict[str, str]) -> None:
        self.name = name
        self.err_path = out / f"{name}.stderr"
        self._err: IO[bytes] = self.err_path.open("wb")
        self._out: IO[str] = (out / f"{name}.stdout").open("w", encoding="utf-8")
        self.lines: list[str] = []
        self._cv = threading.Condition()
        # a session of its own: a terminal's Ctrl-C reaches the harness, which stops it in order
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self._err, env=env,
                                     start_new_session=True, text=True, bufsize=1)
        self.stopped = False
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._out.write(line)
            self._out.flush()
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()
        with self._cv:
            self._cv.notify_all()

    def wait_for(self, pattern: re.Pattern[str], timeout_s: float) -> re.Match[str]:
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._cv:
            while True:
                for line in self.lines[seen:]:
                    m = pattern.search(line)
                    if m:
                        return m
                seen = len(self.lines)
                if self.proc.poll() is not None and not self._reader.is_alive():
                    why = last_line(self.err_path) or f"exit code {self.proc.returncode}"
                    raise HarnessError(f"{self.name} stopped before it was ready: {why}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise HarnessError(f"{self.name} not ready within {timeout_s:g} s "
                                       f"(waiting for {pattern.pattern!r})")
                self._cv.wait(min(left, 0.2))

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, sig)

    def stop(self, timeout_s: float = _STOP_TIMEOUT_S) -> int | None:
        """SIGCONT (a stalled process cannot act on SIGINT), SIGINT, then SIGKILL after ``timeout_s``."""
        self.signal(signal.SIGCONT)
        self.signal(signal.SIGINT)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5.0)
        self._reader.join(2.0)
        self._out.close()
        self._err.close()
        return self.proc.returncode


Series = tuple[np.ndarray, np.ndarray]


class _Observer:
    """Thread-safe collector of what the forwarding port and Zenoh show.

    Every sample is kept raw with its arrival time (harness monotonic s) and its sender's own stamp
    (the vehicle's ``time_boot_ms``, the service's ``t_s``); :meth:`recording` dates each sample by
    its stamp plus the smallest arrival-minus-stamp offset seen from that sender (the least-delayed
    sample), so frames queued behind a stalled process are not mistaken for fresh ones."""

    def __init__(self, drill: Drill, clock: Callable[[], float]) -> None:
        self.drill = drill
        self.clock = clock
        self.lock = threading.Lock()
        #: per vehicle: (arrival, boot_s, north, east, vn, ve) from LOCAL_POSITION_NED
        self.fwd: dict[int, list[tuple[float, float, float, float, float, float]]] = {
            s: [] for s in drill.sysids}
        self.off_vehicle: dict[int, float] = {}
        #: per vehicle: (arrival, t_s, slot_n, slot_e, |published error|, status) from state/<sysid>
        self.state: dict[int, list[tuple[float, float, float, float, float, str]]] = {
            s: [] for s in drill.sysids}
        #: the leader's (t_s, link age s, status) from state/<leader>: a follower's published slot is
        #: the leader's position plus its offset, known only while the service hears the leader (or
        #: flies the reference: the leader published as lost)
        self.leader_age: list[tuple[float, float, str]] = []
        self.off_service = math.inf
        self.modes: dict[int, list[tuple[float, str]]] = {s: [] for s in drill.sysids}
        self.events: list[tuple[float, dict[str, Any]]] = []
        self.topologies: list[tuple[float, float, list[tuple[int, int]], list[int]]] = []
        self.bad_payloads = 0
        self.tool_addr: tuple[str, int] | None = None
        self.frames = 0
        self.bus_wall_s: tuple[float, float] = (math.inf, -math.inf)  # the subscription's life, unix s

    # forwarding port (its reader thread)
    def on_frame(self, msg: Any, t: float) -> None:
        sid = msg.get_srcSystem()
        if sid not in self.fwd:
            return
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            boot = msg.time_boot_ms / 1000.0
            with self.lock:
                self.fwd[sid].append((t, boot, float(msg.x), float(msg.y), float(msg.vx), float(msg.vy)))
                self.off_vehicle[sid] = min(self.off_vehicle.get(sid, math.inf), t - boot)
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == mav.VEHICLE_COMPID:
            name = ardupilot.mode_name(int(msg.custom_mode))
            with self.lock:
                hist = self.modes[sid]
                if not hist or hist[-1][1] != name:
                    hist.append((t, name))

    # zenoh callbacks (zenoh's threads: parse, append, never block)
    def on_state(self, payload: bytes) -> None:
        t = self.clock()
        try:
            d = json.loads(payload)
            sid, t_s = int(d["sysid"]), float(d["t_s"])
            slot = (float(d["slot_ned_m"][0]), float(d["slot_ned_m"][1]))
            err = math.hypot(float(d["error_m"][0]), float(d["error_m"][1]))
            status = str(d["status"]).lower()
            age = d.get("link_age_s")
            age_s = math.inf if age is None else float(age)
        except (ValueError, KeyError, TypeError, IndexError):
            self.bad_payloads += 1
            return
        if sid not in self.state:
            return
        with self.lock:
            self.state[sid].append((t, t_s, slot[0], slot[1], err, status))
            if sid == self.drill.leader:
                self.leader_age.append((t_s, age_s, status))
            self.off_service = min(self.off_service, t - t_s)

    def on_event(self, payload: bytes) -> None:
        t = self.clock()
        try:
            d = json.loads(payload)
            str(d["kind"])
            float(d["t_s"])
        except (ValueError, KeyError, TypeError):
            self.bad_payloads += 1
            return
        with self.lock:
            self.events.append((t, d))

    def on_topology(self, payload: bytes) -> None:
        t = self.clock()
        try:
            d = json.loads(payload)
            t_s = float(d["t_s"])
            edges = [(int(a), int(b)) for a, b in d["edges"]]
            pinned = [int(p) for p in d["pinned"]]
        except (ValueError, KeyError, TypeError):
            self.bad_payloads += 1
            return
        with self.lock:
            self.topologies.append((t, t_s, edges, pinned))

    def _service_time(self, t_arr: float, t_s: float) -> float:
        """When the service stamped ``t_s`` (harness clock); the arrival time until a state came."""
        return t_s + self.off_service if math.isfinite(self.off_service) else t_arr

    def errors(self) -> tuple[dict[int, Series], dict[int, Series]]:
        """Per vehicle (times, |forwarding-port position - published slot|) at each published slot's
        time, and (times, |published error|); caller holds the lock.

        A follower's slot published while the service did not hear the leader (its published link age
        over ``_LEADER_HEARD_S``, the virtual leader not on) is the stale leader sample plus the offset,
        not a slot: such a sample is NaN (not judged), as a position without a fresh forwarded one is.
        In a fleet stall every vehicle is silent and the published slots freeze while the frames the
        fleet sends on resume are dated inside the stall: compared, they read as metres of error
        that no aircraft had (measured: 8-13 m in the 0.3-0.6 s fleet stalls, all followers alike)."""
        out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        svc: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        la = np.asarray([(t_s, age) for t_s, age, st in self.leader_age if st != "lost"] or
                        np.empty((0, 2)), dtype=float).reshape(-1, 2)
        stale_leader = la[la[:, 1] > _LEADER_HEARD_S, 0]  # service times (t_s) the leader was not heard
        for s in self.drill.sysids:
            st = np.asarray(self.state[s], dtype=object).reshape(-1, 6)
            ts = st[:, 1].astype(float) + self.off_service if st.size else np.empty(0)
            svc[s] = (ts, st[:, 4].astype(float) if st.size else np.empty(0))
            fw = np.asarray(self.fwd[s], dtype=float).reshape(-1, 6)
            if not st.size or not fw.size:
                out[s] = (np.empty(0), np.empty(0))
                continue
            tf = fw[:, 1] + self.off_vehicle[s]
            order = np.argsort(tf, kind="stable")
            tf, fw = tf[order], fw[order]
            k = np.clip(np.searchsorted(tf, ts), 1, tf.size - 1) if tf.size > 1 else np.zeros(ts.size, int)
            if tf.size > 1:  # the nearer of the two neighbours
                k = np.where(np.abs(tf[k - 1] - ts) < np.abs(tf[k] - ts), k - 1, k)
            dt = ts - tf[k]
            n = fw[k, 2] + fw[k, 4] * dt
            e = fw[k, 3] + fw[k, 5] * dt
            err = np.hypot(n - st[:, 2].astype(float), e - st[:, 3].astype(float))
            known = np.abs(dt) <= _FWD_STALE_S
            if s != self.drill.leader and stale_leader.size:
                known &= ~np.isin(st[:, 1].astype(float), stale_leader)
            out[s] = (ts, np.where(known, err, np.nan))
        return out, svc

    def unsettled(self) -> str:
        """Why the formation is not settled (for the error message)."""
        with self.lock:
            for s in self.drill.sysids:
                modes, st = self.modes[s], self.state[s]
                mode = modes[-1][1] if modes else "unknown"
                status = st[-1][5] if st else "unknown"
                if mode != "GUIDED" or status != "active":
                    return f"vehicle {s} in {mode}, published {status}"
        return "followers off their slots"

    def worst_now(self, t: float, max_age_s: float = 0.5) -> float:
        """The worst follower error among the latest published slots: the settle test, on a
        formation that is not being drilled yet. inf while a vehicle is not in GUIDED or not
        published as active (a stall of the machine itself may have upset the formation), or has no
        sample that fresh."""
        with self.lock:
            for s in self.drill.sysids:
                modes, st = self.modes[s], self.state[s]
                if not modes or modes[-1][1] != "GUIDED" or not st or st[-1][5] != "active":
                    return math.inf
            worst = 0.0
            for s in self.drill.followers:
                st, fw = self.state[s], self.fwd[s]
                if not st or not fw or t - st[-1][0] > max_age_s or t - fw[-1][0] > max_age_s:
                    return math.inf
                _, _, sn, se, _, _ = st[-1]
                ta, _, n, e, vn, ve = fw[-1]
                dt = st[-1][0] - ta
                worst = max(worst, math.hypot(n + vn * dt - sn, e + ve * dt - se))
            return worst

    def recording(self, t0: float, end: float, commands: list[CommandSent], pending: int) -> Recording:
        with self.lock:
            errors, svc = self.errors()
            decisions = [DecisionSeen(self._service_time(t, float(d["t_s"])) - t0, str(d["kind"]),
                                      d.get("sysid"), str(d.get("reason", ""))) for t, d in self.events]
            decisions.sort(key=lambda x: x.t_s)
            statuses: dict[int, list[tuple[float, str]]] = {}
            for s, hist in self.state.items():
                seq: list[tuple[float, str]] = []
                for t, t_s, _, _, _, status in hist:
                    if not seq or seq[-1][1] != status:
                        seq.append((self._service_time(t, t_s) - t0, status))
                statuses[s] = seq
            return Recording(
                errors={s: (t - t0, e) for s, (t, e) in errors.items()},
                service_errors={s: (t - t0, e) for s, (t, e) in svc.items()},
                modes={s: [(t - t0, m) for t, m in h] for s, h in self.modes.items()},
                statuses=statuses, decisions=decisions,
                topologies=[(self._service_time(t, t_s) - t0, e, p) for t, t_s, e, p in self.topologies],
                commands=list(commands), commands_pending=pending, end_s=end - t0)


def _forward_reader(sock: socket.socket, obs: _Observer, stop: threading.Event) -> None:
    codec = mav.make_codec(OPERATOR_SYSID, 190)
    while not stop.is_set():
        try:
            data, addr = sock.recvfrom(65536)
        except TimeoutError:
            continue
        except OSError:
            return
        t = obs.clock()
        obs.tool_addr = addr
        try:
            msgs = codec.parse_buffer(data) or []
        except Exception:  # pymavlink raises on garbage even with robust parsing: count and go on
            obs.bad_payloads += 1
            continue
        for m in msgs:
            obs.frames += 1
            obs.on_frame(m, t)


def _control(port: int, line: str, timeout_s: float = 2.0) -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.sendto(line.encode(), ("127.0.0.1", port))
        try:
            return s.recv(8192).decode("utf-8", "replace")
        except TimeoutError:
            return f"error no reply from the control port within {timeout_s:g} s"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _free_udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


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
    obs = _Observer(drill, clock)
    fwd = _free_udp_socket()
    stop = threading.Event()
    reader = threading.Thread(target=_forward_reader, args=(fwd, obs, stop), name="forward", daemon=True)
    reader.start()
    endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
    life_s = settle_timeout + horizon + 30.0  # the processes end by themselves even if we cannot stop them
    serve: _Proc | None = None
    fleet: _Proc | None = None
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
        serve = _Proc("serve", [sys.executable, "-m", "gcs.cli", "serve", "--listen", "127.0.0.1:0",
                                "--forward", f"127.0.0.1:{fwd.getsockname()[1]}",
                                "--zenoh-listen", endpoint, "--formation-id", FORMATION_ID,
                                "--event-log", str(out / "events.jsonl"), "--tlog-dir", str(out),
                                "--credentials", str(out / "credentials"),
                                "--duration", f"{life_s:g}", *(drill.serve_args or [])], out, _env())
        port = int(serve.wait_for(_LISTEN_RE, _START_TIMEOUT_S).group(1))
        fleet = _Proc("fleet", [sys.executable, "-m", "vehicle_sim.cli", "--count", str(len(drill.sysids)),
                                "--base-port", "0", "--out", f"127.0.0.1:{port}", "--control-port", "0",
                                "--duration", f"{life_s + 30.0:g}"], out, _env())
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
        resume: list[tuple[float, _Proc]] = []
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


def _open_session(endpoint: str, obs: _Observer, credentials_dir: Path) -> Any:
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


def _act(a: Any, control_port: int, serve: _Proc, fleet: _Proc, fwd: socket.socket, obs: _Observer,
         endpoint: str, pool: ThreadPoolExecutor, futures: list[tuple[float, str, Future[Any]]], rel: float,
         resume: list[tuple[float, _Proc]], now: float, credentials_dir: Path) -> str:
    """Carry out one action from outside; the control port's or signal's result as text."""
    do = a.do
    if do in ("cut", "restore"):
        return _checked(_control(control_port, f"{do} {a.sysid}"), do)
    if do == "set":
        return _checked(_control(control_port, f"set {a.sysid} {a.name} {a.value:g}"), do)
    if do == "push":
        return _checked(_control(control_port, f"push {a.sysid} {a.north_m:g} {a.east_m:g}"), do)
    if do == "fault":
        from protocol import sim_params
        from protocol.faults import ActuatorFault, FaultKind

        fault = ActuatorFault.failure() if a.failure else ActuatorFault(FaultKind.CONSTANT, (a.mu, a.mu))
        return "; ".join(_checked(_control(control_port, f"set {a.sysid} {n} {v:g}"), do)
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


def _checked(reply: str, what: str) -> str:
    if not reply.startswith("ok"):
        raise HarnessError(f"{what}: the fleet's control port answered {reply!r}")
    return reply


def _crosscheck(log_path: Path, obs: _Observer, rec: Recording,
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
