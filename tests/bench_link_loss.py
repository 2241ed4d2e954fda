"""Benchmark: false link losses on a lossy, jittery link, live (``false_link_loss_per_hour``).

A 5-vehicle ``vehicle-sim`` fleet talks to ``gcs serve`` (adaptive liveness, security schema on, Zenoh
off) through a loopback UDP proxy in this process that drops each vehicle-to-GCS datagram with
probability 0.2 and delays the rest by U(0, 20 ms) (so they also arrive reordered); the GCS-to-vehicle
direction passes untouched (what is judged is the GCS's view of the vehicles' links). Every link stays
up for the whole run, so every ``vehicle_lost`` in the service's event log is a false loss. A loss that
comes with three or more other vehicles' losses within 1 s is counted apart as ``common_mode`` (a stall
of one of the processes on a loaded machine: issue 13 item 2's case, not a link's statistics), and so is
every loss in the first ``STARTUP_S`` (15 s) of the formation, ``startup``: the service's own start-up
(the first ticks, gc.freeze, the schema arming) stalls it for 0.3-0.5 s on a loaded machine, which
every link then shows at once (measured the same with the fixed 0.25 s timeout). ``per_link_hour``
counts the rest over the link-hours after the start-up.

Takes ``BENCH_LINK_LOSS_S`` seconds of formation flight (default 600: about 11 minutes with start-up).
"""

from __future__ import annotations

import heapq
import json
import os
import random
import select
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from tests.live_helpers import Proc, start_fleet, start_gcs

LOSS, JITTER_S = 0.2, 0.02
STARTUP_S = 15.0
#: four or more vehicles lost within this of each other (by last frame) are one common-mode event: a
#: starved fleet process was measured silencing its five vehicles one after the other over 0.42 s
COMMON_WINDOW_S = 1.0
Addr = tuple[str, int]


class LossyProxy:
    """Vehicles send to :attr:`port`; each datagram goes on to ``upstream`` from a socket of its own per
    vehicle address (so the GCS sees one address per vehicle and its replies find the way back), dropped
    with probability ``loss`` or delayed by U(0, ``jitter_s``). Replies pass back at once."""

    def __init__(self, upstream: Addr, loss: float, jitter_s: float, seed: int = 1) -> None:
        self.upstream, self.loss, self.jitter_s = upstream, loss, jitter_s
        self.rng = random.Random(seed)
        self.down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.down.bind(("127.0.0.1", 0))
        self.port = int(self.down.getsockname()[1])
        self.ups: dict[Addr, socket.socket] = {}
        self.back: dict[socket.socket, Addr] = {}
        self.sent = self.dropped = 0
        self._due: list[tuple[float, int, socket.socket, bytes]] = []
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-proxy", daemon=True)
        self._thread.start()

    def _up(self, addr: Addr) -> socket.socket:
        s = self.ups.get(addr)
        if s is None:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            self.ups[addr] = s
            self.back[s] = addr
        return s

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            while self._due and self._due[0][0] <= now:
                _, _, s, data = heapq.heappop(self._due)
                s.sendto(data, self.upstream)
                self.sent += 1
            timeout = min(0.05, max(0.0, self._due[0][0] - now)) if self._due else 0.05
            readable, _, _ = select.select([self.down, *self.back], [], [], timeout)
            for s in readable:
                data, addr = s.recvfrom(65535)
                if s is self.down:
                    if self.rng.random() < self.loss:
                        self.dropped += 1
                        continue
                    self._n += 1
                    due = time.monotonic() + self.rng.uniform(0.0, self.jitter_s)
                    heapq.heappush(self._due, (due, self._n, self._up(addr), data))
                else:
                    self.down.sendto(data, self.back[s])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in [self.down, *self.ups.values()]:
            s.close()


def _events(log: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []


def false_link_loss(seconds: float, adaptive: bool = True) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-link-loss-") as tmp:
        log = Path(tmp) / "events.jsonl"
        cfg = Path(tmp) / "serve.toml"
        cfg.write_text(f"[bus]\nenabled = false\n[security]\nevent_log = '{log}'\n"
                       f"[link]\nlink_adaptive = {'true' if adaptive else 'false'}\n")
        procs: list[Proc] = []
        proxy: LossyProxy | None = None
        try:
            gcs, port = start_gcs("--config", str(cfg), "--listen", "127.0.0.1:0", "--no-forward",
                                  "--no-tlog")
            procs.append(gcs)
            proxy = LossyProxy(("127.0.0.1", port), LOSS, JITTER_S)
            fleet, _, _ = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{proxy.port}")
            procs.append(fleet)
            gcs.wait_line(r"^gcs: formation started", 60.0)
            t0 = time.monotonic()
            time.sleep(seconds)
            flown = time.monotonic() - t0
            sent, dropped = proxy.sent, proxy.dropped
        finally:
            if proxy is not None:
                proxy.close()
            for p in reversed(procs):
                p.kill()
        lost = [e for e in _events(log) if e["kind"] == "vehicle_lost"]
    times = [float((e.get("detail") or {}).get("last_frame_s") or e["t_s"]) for e in lost]
    each = [(e.get("sysid"), round(t, 3), (e.get("detail") or {}).get("limit_s"))
            for e, t in zip(lost, times, strict=True)]
    startup = sum(1 for t in times if t < STARTUP_S)
    steady = [t for t in times if t >= STARTUP_S]
    common = sum(1 for t in steady if sum(1 for u in steady if abs(u - t) <= COMMON_WINDOW_S) >= 4)
    link_hours = 5 * (flown - STARTUP_S) / 3600.0
    losses = len(steady) - common
    return {"per_link_hour": round(losses / link_hours, 3), "losses": losses, "common_mode": common,
            "startup": startup, "link_hours": round(link_hours, 3), "minutes": round(flown / 60.0, 2),
            "loss_measured": round(dropped / max(1, dropped + sent), 4), "jitter_s": [0.0, JITTER_S],
            "goal": 0, "adaptive": adaptive, "each": each}


def run() -> dict[str, Any]:
    seconds = float(os.environ.get("BENCH_LINK_LOSS_S", "600"))
    adaptive = os.environ.get("BENCH_LINK_ADAPTIVE", "1") != "0"
    return {"false_link_loss_per_hour": false_link_loss(seconds, adaptive)}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
