"""What a drill sees, as an operator sees it: the forwarding port's positions and modes and Zenoh's
slots, statuses, topologies and decisions, collected thread-safely and dated on the harness clock."""

from __future__ import annotations

import json
import math
import socket
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from gcs.drills.matrix import Drill
from gcs.drills.measure import CommandSent, DecisionSeen, Recording
from protocol import ardupilot
from protocol import mavlink as mav

__all__ = ["OPERATOR_SYSID", "Observer", "Series", "forward_reader"]

OPERATOR_SYSID = 254  # an operator's MAVProxy beside the ground station (which is 255)
_FWD_STALE_S = 0.2  # a forwarded position older than this is not used against a slot
#: a follower's published slot is judged only while the service heard the leader this recently (5
#: telemetry periods at 50 Hz): an older leader sample is the stale leader plus the offset, not a slot
_LEADER_HEARD_S = 0.1

Series = tuple[np.ndarray, np.ndarray]


class Observer:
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



def forward_reader(sock: socket.socket, obs: Observer, stop: threading.Event) -> None:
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
