"""Loopback helpers for the live tests: real processes (``vehicle-sim``, ``gcs serve``) and a probe.

* :class:`Proc`: a subprocess whose stdout/stderr lines are read by threads, so start-up waits honour
  their timeout (a blocking ``readline`` would not), and whose failure to start raises with the real
  output. ``stop()`` sends a signal and returns the exit code; ``kill()`` never hides the output.
* :class:`Probe`: a plain UDP socket the ground station forwards the fleet's traffic to
  (``--forward 127.0.0.1:<probe.port>``); it keeps every vehicle's latest LOCAL_POSITION_NED and
  HEARTBEAT, so a test measures the formation from the vehicles' own telemetry, independently of the
  ground station's arithmetic.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from protocol.link import DatagramParser
from protocol.mavlink import make_codec

REPO = Path(__file__).resolve().parent.parent
LOOPBACK = "127.0.0.1"
READY_GCS = re.compile(r"^gcs: listening udp ([\d.]+):(\d+)")
VEHICLE_LINE = re.compile(r"^vehicle (\d+): sysid (\d+) udp ([\d.]+):(\d+) -> (.*)$")
CONTROL_LINE = re.compile(r"^control: udp ([\d.]+):(\d+)$")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


class Proc:
    """A subprocess of this repository's code (``python -m MODULE ARGS``) with line readers."""

    def __init__(self, module: str, args: Sequence[str], *, cwd: Path = REPO) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        env["PYTHONUNBUFFERED"] = "1"
        self.argv = [sys.executable, "-m", module, *args]
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     cwd=cwd, env=env)
        self.out: list[str] = []
        self.out_t: list[float] = []  # when each stdout line was read (time.monotonic())
        self.err: list[str] = []
        self._cond = threading.Condition()
        self.last_match_t = 0.0
        self._threads = [threading.Thread(target=self._read, args=(f, buf), daemon=True)
                         for f, buf in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for t in self._threads:
            t.start()

    def _read(self, f: Any, buf: list[str]) -> None:
        for line in f:
            with self._cond:
                buf.append(line.rstrip("\n"))
                if buf is self.out:
                    self.out_t.append(time.monotonic())
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_line(self, pattern: str | re.Pattern[str], timeout: float, start: int = 0) -> re.Match[str]:
        """The first stdout line from index ``start`` on matching ``pattern``; AssertionError (with the
        process's output) on timeout or exit. :attr:`last_match_t` is when that line was read."""
        rx = re.compile(pattern) if isinstance(pattern, str) else pattern
        deadline = time.monotonic() + timeout
        seen = start
        with self._cond:
            while True:
                for i in range(seen, len(self.out)):
                    m = rx.search(self.out[i])
                    if m is not None:
                        self.last_match_t = self.out_t[i]
                        return m
                seen = len(self.out)
                if self.proc.poll() is not None and all(not t.is_alive() for t in self._threads):
                    raise AssertionError(f"{self.argv} exited with {self.proc.returncode} before "
                                         f"{rx.pattern!r}:\n{self.text()}")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"no line {rx.pattern!r} within {timeout} s from {self.argv}:\n"
                                         f"{self.text()}")
                self._cond.wait(min(remaining, 0.2))

    def text(self) -> str:
        with self._cond:
            return "stdout:\n" + "\n".join(self.out[-60:]) + "\nstderr:\n" + "\n".join(self.err[-60:])

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired as exc:
            self.proc.kill()
            self.proc.wait(5)
            raise AssertionError(
                f"{self.argv} did not stop within {timeout} s after {sig!r}:\n{self.text()}") from exc
        for t in self._threads:
            t.join(2.0)
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        for t in self._threads:
            t.join(2.0)


def start_fleet(*args: str, timeout: float = 30.0) -> tuple[Proc, dict[int, int], int | None]:
    """``vehicle-sim ARGS``; returns (process, {sysid: port}, control port) once it is ready."""
    p = Proc("vehicle_sim.cli", list(args))
    p.wait_line(r"^fleet ready", timeout)
    ports: dict[int, int] = {}
    control: int | None = None
    for line in p.out:
        if (m := VEHICLE_LINE.match(line)) is not None:
            ports[int(m.group(2))] = int(m.group(4))
        elif (m := CONTROL_LINE.match(line)) is not None:
            control = int(m.group(2))
    return p, ports, control


def start_gcs(*args: str, timeout: float = 30.0) -> tuple[Proc, int]:
    """``gcs serve ARGS``; returns (process, listening port) once it listens."""
    p = Proc("gcs.serve_cli", ["serve", *args])
    m = p.wait_line(READY_GCS, timeout)
    return p, int(m.group(2))


def control(port: int, line: str, timeout: float = 2.0) -> str:
    """One command to a fleet's loopback text control port."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        s.settimeout(timeout)
        s.sendto(line.encode(), (LOOPBACK, port))
        data, _ = s.recvfrom(65535)
        return data.decode()


class Probe:
    """Receives the traffic the ground station forwards; latest position and mode per sysid."""

    def __init__(self, offsets: dict[int, tuple[float, float]] | None = None, leader: int = 1) -> None:
        """With ``offsets`` (sysid -> formation offset north/east, m), every leader sample appends
        (arrival time, {sysid: |formation error|}) to :attr:`errors`."""
        self.offsets = offsets
        self.leader = leader
        self.errors: list[tuple[float, dict[int, float]]] = []
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.1)
        self.parser = DatagramParser(make_codec(250, 1))
        #: sysid -> (vehicle time s, north, east, v_north, v_east) of the latest LOCAL_POSITION_NED
        self.pos: dict[int, tuple[float, float, float, float, float]] = {}
        self.mode: dict[int, int] = {}
        #: sysid -> [(arrival time, custom_mode)] of every autopilot HEARTBEAT
        self.modes: dict[int, list[tuple[float, int]]] = {}
        #: sysid -> (north, east) of the latest POSITION_TARGET_LOCAL_NED (the target the vehicle flies)
        self.target: dict[int, tuple[float, float]] = {}
        self.targets_seen: dict[int, int] = {}
        self.heard: dict[int, float] = {}
        self.history: deque[tuple[float, int, float, float]] = deque(maxlen=500_000)
        self.types: set[str] = set()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            with self._cond:
                for m in self.parser.parse(data):
                    s = m.get_srcSystem()
                    t = m.get_type()
                    self.types.add(t)
                    self.heard[s] = now
                    if t == "LOCAL_POSITION_NED":
                        self.pos[s] = (m.time_boot_ms / 1000.0, float(m.x), float(m.y), float(m.vx),
                                       float(m.vy))
                        self.history.append((now, s, float(m.x), float(m.y)))
                        if s == self.leader and self.offsets is not None and \
                                all(k in self.pos for k in self.offsets):
                            self.errors.append((now, self._errors_locked(self.offsets, self.leader)))
                    elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
                        self.mode[s] = int(m.custom_mode)
                        self.modes.setdefault(s, []).append((now, int(m.custom_mode)))
                    elif t == "POSITION_TARGET_LOCAL_NED":
                        self.target[s] = (float(m.x), float(m.y))
                        self.targets_seen[s] = self.targets_seen.get(s, 0) + 1
                self._cond.notify_all()

    def formation_errors(self, offsets: dict[int, tuple[float, float]], leader: int = 1) -> dict[int, float]:
        """|p_i - p_leader - h_i| (m) per follower from the latest samples, all moved with their velocity
        to the newest sample's time (the vehicles of one fleet share its clock: time_boot_ms)."""
        with self._cond:
            return self._errors_locked(offsets, leader)

    def _errors_locked(self, offsets: dict[int, tuple[float, float]], leader: int) -> dict[int, float]:
        pos = self.pos
        t_ref = max(pos[s][0] for s in (leader, *offsets))

        def at(s: int) -> tuple[float, float]:
            t, n, e, vn, ve = pos[s]
            return n + vn * (t_ref - t), e + ve * (t_ref - t)

        ln, le = at(leader)
        out = {}
        for s, (dn, de) in offsets.items():
            n, e = at(s)
            out[s] = float(((n - ln - dn) ** 2 + (e - le - de) ** 2) ** 0.5)
        return out

    def wait(self, pred: Callable[[Probe], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not pred(self):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"probe: {what} not seen within {timeout} s "
                                         f"(modes {self.mode}, heard {sorted(self.heard)})")
                self._cond.wait(min(remaining, 0.2))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


class LossyProxy:
    """A UDP proxy between a fleet and a ground station that drops and delays datagrams (both ways).

    The fleet streams to :attr:`port`; per vehicle source address the proxy opens an upstream socket to
    ``target``, so the ground station sees one address per vehicle and its replies find their way back.
    Each datagram is dropped with probability ``drop`` and otherwise delayed by U(0, ``jitter_s``)
    (so datagrams may be reordered). A seeded RNG keeps runs comparable; the thread stops on close().
    """

    def __init__(self, target: tuple[str, int], drop: float = 0.2, jitter_s: float = 0.02, seed: int = 1
                 ) -> None:
        import heapq
        import random
        import selectors

        self._heapq = heapq
        self.target = target
        self.drop = drop
        self.jitter_s = jitter_s
        self.rng = random.Random(seed)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind((LOOPBACK, 0))
        self.front.setblocking(False)
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.front, selectors.EVENT_READ, None)
        self.up: dict[tuple[str, int], socket.socket] = {}
        self.pending: list[tuple[float, int, socket.socket, bytes, tuple[str, int]]] = []
        self._n = 0
        self.forwarded = 0
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.front.getsockname()[1])

    def _schedule(self, sock: socket.socket, data: bytes, dest: tuple[str, int]) -> None:
        if self.rng.random() < self.drop:
            self.dropped += 1
            return
        self._n += 1
        due = time.monotonic() + self.rng.uniform(0.0, self.jitter_s)
        self._heapq.heappush(self.pending, (due, self._n, sock, data, dest))

    def _loop(self) -> None:
        import selectors

        while not self._stop.is_set():
            now = time.monotonic()
            while self.pending and self.pending[0][0] <= now:
                _, _, sock, data, dest = self._heapq.heappop(self.pending)
                try:
                    sock.sendto(data, dest)
                    self.forwarded += 1
                except OSError:
                    pass
            timeout = 0.002 if self.pending else 0.05
            for key, _ in self.sel.select(timeout):
                rsock = key.fileobj
                assert isinstance(rsock, socket.socket)
                while True:
                    try:
                        data, addr = rsock.recvfrom(65535)
                    except (BlockingIOError, OSError):
                        break
                    if key.data is None:  # from a vehicle: on to the ground station via its own socket
                        up = self.up.get(addr)
                        if up is None:
                            up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                            up.bind((LOOPBACK, 0))
                            up.setblocking(False)
                            self.up[addr] = up
                            self.sel.register(up, selectors.EVENT_READ, addr)
                        self._schedule(up, data, self.target)
                    else:  # from the ground station: back to that vehicle
                        self._schedule(self.front, data, key.data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in [self.front, *self.up.values()]:
            s.close()
        self.sel.close()


def fleet_stats(port: int) -> dict[str, Any]:
    """The fleet's counters (control port ``stats``) as a dict; vehicles keyed by sysid (int)."""
    import json

    data = json.loads(control(port, "stats"))
    data["vehicles"] = {int(k): v for k, v in data["vehicles"].items()}
    return dict(data)


def serve_config(tmp_path: Path, offsets: dict[int, tuple[float, float]], extra: str = "") -> Path:
    """A ``gcs serve`` TOML with these formation offsets (sysid -> north/east, m), security off, no
    Zenoh (these tests do not use it, and a taken default endpoint now stops the start)."""
    rows = ", ".join(f"[{dn}, {de}]" for dn, de in offsets.values())
    f = tmp_path / "serve.toml"
    f.write_text(f"[bus]\nenabled = false\n[control]\nh = [{rows}]\n[security]\nenabled = false\n{extra}")
    return f


PAPER_OFFSETS = {2: (10.0, 10.0), 3: (20.0, 20.0), 4: (30.0, 30.0), 5: (40.0, 40.0)}
FORMATION_STARTED = re.compile(r"circle centre \(N, E\) = \((-?[\d.]+), (-?[\d.]+)\) m")
LINK_LOST = re.compile(r"^gcs t=([\d.]+)s: vehicle (\d+) link lost")
