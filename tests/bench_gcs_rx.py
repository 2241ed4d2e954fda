"""Benchmark of the ground station's receive path under a garbage flood (``run() -> dict``; not a test).

Loopback only, bounded (~45 s). A 5-vehicle ``vehicle-sim`` fleet flies with ``gcs serve`` (real
processes); 3 s after the formation starts, a flooder process (:mod:`tests.gcs_flood_helpers`) sends
garbage datagrams at :data:`FLOOD_HZ` to the ground station's port for :data:`FLOOD_S` seconds. The
kernel's per-socket drop counter (``/proc/net/udp``) before and after says how many datagrams the
ground station did not take off its socket.

Figures:

* ``gcs_rx_datagrams_per_s``: flood datagrams the ground station drained from its socket per second
  (sent minus the socket's kernel drops, over the flood's duration), with ``gcs_rx_flood_sent_per_s``
  (what the flooder managed on this machine) and ``gcs_rx_kernel_drops``;
* ``gcs_rx_false_link_losses``: "link lost" verdicts while the vehicles kept streaming (target 0);
* ``gcs_rx_shed``: datagrams of the flood dropped by the ground station's own shedding;
* ``gcs_rx_tick_lateness_p99_ms`` over the whole run, ``gcs_rx_load_avg_1m`` of the machine;
* ``gcs_rx_gate_accepted`` / ``gcs_rx_gate_rejected``: the telemetry gate's verdicts on the vehicles'
  positions over the run (target: no rejection of a real vehicle).
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import time
from pathlib import Path
from typing import Any

from tests.gcs_flood_helpers import flood_result, rss_mb, start_flood
from tests.live_helpers import PAPER_OFFSETS, Proc, serve_config, start_fleet, start_gcs

FLOOD_HZ = 120_000.0
FLOOD_S = 15.0
LOST = re.compile(r"^gcs t=([\d.]+)s: vehicle (\d+) link lost")


def socket_drops(port: int) -> int:
    """The kernel's drop counter of the IPv4 UDP socket bound to 127.0.0.1:``port``."""
    want = f"0100007F:{port:04X}"
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[1] == want:
            return int(f[-1])
    raise RuntimeError(f"no UDP socket on 127.0.0.1:{port} in /proc/net/udp")


class FlownFleet:
    """``gcs serve`` (report, event log in a temporary directory) flying a 5-vehicle fleet."""

    def __init__(self, duration_s: float) -> None:
        self.tmp = Path(tempfile.mkdtemp(prefix="bench-gcs-"))
        self.report = self.tmp / "report.json"
        self.gcs: Proc
        self.gcs, self.port = start_gcs(
            "--config", str(serve_config(self.tmp, PAPER_OFFSETS)), "--listen", "127.0.0.1:0", "--no-forward",
            "--no-tlog", "--no-zenoh", "--event-log", str(self.tmp / "events.jsonl"), "--duration",
            str(duration_s), "--report", str(self.report))
        self.fleet: Proc | None = None
        try:
            self.fleet, _, _ = start_fleet("--count", "5", "--base-port", "0", "--out",
                                           f"127.0.0.1:{self.port}")
            self.gcs.wait_line(r"^gcs: formation started", 60.0)
        except BaseException:
            self.close()
            raise

    def finish(self, timeout_s: float) -> dict[str, Any]:
        self.gcs.proc.wait(timeout_s)
        return dict(json.loads(self.report.read_text()))

    def losses(self) -> int:
        return sum(1 for line in self.gcs.out if LOST.match(line))

    def close(self) -> None:
        for p in (self.fleet, self.gcs):
            if p is not None and p.proc.poll() is None:
                p.kill()


def run() -> dict[str, Any]:
    ff = FlownFleet(duration_s=FLOOD_S + 12.0)
    try:
        time.sleep(3.0)
        d0 = socket_drops(ff.port)
        rss0 = rss_mb(ff.gcs.proc.pid)
        t0 = time.monotonic()
        fl = start_flood(("127.0.0.1", ff.port), FLOOD_HZ, FLOOD_S)
        sent = flood_result(fl, FLOOD_S + 30.0)
        flood_s = time.monotonic() - t0
        drops = socket_drops(ff.port) - d0
        rss1 = rss_mb(ff.gcs.proc.pid)
        rep = ff.finish(60.0)
    finally:
        ff.close()
    link = rep["link"]
    return {
        "gcs_rx_datagrams_per_s": round((sent - drops) / FLOOD_S),
        "gcs_rx_flood_sent_per_s": round(sent / FLOOD_S),
        "gcs_rx_flood_wall_s": round(flood_s, 2),
        "gcs_rx_kernel_drops": drops,
        "gcs_rx_shed": int(link.get("rx_shed", 0)),
        "gcs_rx_false_link_losses": ff.losses(),
        "gcs_rx_tick_lateness_p99_ms": round(float(rep.get("lateness_p99_ms", 0.0)), 2),
        "gcs_rx_late_ticks": int(rep["late_ticks"]),
        "gcs_rx_ticks": int(rep["ticks"]),
        "gcs_rx_rss_during_flood_mb": [round(rss0, 1), round(rss1, 1)],
        "gcs_rx_load_avg_1m": round(os.getloadavg()[0], 2),
        # the telemetry gate over the whole run (normal flight; the flood is not from a vehicle address)
        "gcs_rx_gate_accepted": sum(int(g["accepted"]) for g in rep["gate"].values()),
        "gcs_rx_gate_rejected": sum(int(g["rejected"]) for g in rep["gate"].values()),
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
