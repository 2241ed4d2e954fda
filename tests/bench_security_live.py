"""Benchmark: from a vehicle's link cut to the rewired topology applied, live (``link_cut_to_topology_s``).

A 5-vehicle ``vehicle-sim`` fleet and ``gcs serve`` (security schema on, Zenoh off: the bus does not
sit between the cut and the decision) as subprocesses on loopback. Ten times: cut sysid 5 through the
fleet's control port (SIM_LINK_CUT = 1), wait for the decision, restore, wait for the rejoin. The
figure is read from the service's JSONL event log: the vehicle's last valid frame (``vehicle_lost``'s
``last_frame_s``) to the tick that installed the rewired graph (the ``link_lost`` decision's ``t_s``),
both on the service's clock. Goal (issue 13): median <= 0.15 s on a clean link, with the adaptive limit
(gcs.links.gap_model; its value at each cut is reported, ``limit_median_s``) plus up to one tick.
"""

from __future__ import annotations

import contextlib
import json
import math
import statistics
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tests.live_helpers import Proc, control, start_fleet, start_gcs

CUTS = 10
SETTLE_S = 15.0


def _events(log: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []


def _of(log: Path, kind: str, sysid: int) -> list[dict[str, Any]]:
    return [e for e in _events(log) if e["kind"] == kind and e["sysid"] == sysid]


def _wait(pred: Any, timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while not (value := pred()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"bench_security_live: no {what} within {timeout} s")
        time.sleep(0.05)
    return value


@contextlib.contextmanager
def formation(prefix: str, security: str = "") -> Iterator[tuple[Proc, Proc, int, Path]]:
    """A 5-vehicle fleet and ``gcs serve`` (Zenoh off, the event log in a temporary folder, extra
    ``[security]`` lines ``security``) on loopback, flying; (gcs, fleet, control port, event log).
    Both processes are killed on exit."""
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        log = Path(tmp) / "events.jsonl"
        cfg = Path(tmp) / "serve.toml"
        cfg.write_text(f"[bus]\nenabled = false\n[security]\nevent_log = '{log}'\n{security}")
        procs: list[Proc] = []
        try:
            gcs, port = start_gcs("--config", str(cfg), "--listen", "127.0.0.1:0", "--no-forward",
                                  "--no-tlog")
            procs.append(gcs)
            fleet, _, ctl = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                        "--control-port", "0")
            procs.append(fleet)
            assert ctl is not None
            gcs.wait_line(r"^gcs: formation started", 30.0)
            yield gcs, fleet, ctl, log
        finally:
            for p in reversed(procs):
                p.kill()


def link_cut_to_topology(cuts: int = CUTS) -> dict[str, Any]:
    with formation("bench-security-", "rejoin_after_s = 1.0\n") as (_gcs, _fleet, ctl, log):
        # settle: the start-up (synthesis, the first ticks, gc.freeze) is out of each link's window of
        # gaps (512, about 5 s of datagrams) before the first cut
        time.sleep(SETTLE_S)
        latencies, limits = [], []
        for i in range(cuts):
            control(ctl, "cut 5")
            lost = _wait(lambda n=i: _of(log, "link_lost", 5)[n:], 5.0, "link_lost decision")[0]
            vl = _of(log, "vehicle_lost", 5)[i]
            latencies.append(lost["t_s"] - vl["detail"]["last_frame_s"])
            limits.append(vl["detail"].get("limit_s", math.nan))
            control(ctl, "restore 5")
            # a short cut resumes at once (link_restored); a flapping one rejoins staged (rejoin)
            _wait(lambda n=i: (_of(log, "rejoin", 5) + _of(log, "link_restored", 5))[n:], 10.0,
                  "rejoin or link_restored")
            time.sleep(0.5)
    return {"median": round(statistics.median(latencies), 4), "min": round(min(latencies), 4),
            "max": round(max(latencies), 4), "n": len(latencies), "goal_s": 0.15,
            "limit_median_s": round(statistics.median(limits), 4), "limits_s": limits}


def run() -> dict[str, Any]:
    return {"link_cut_to_topology_s": link_cut_to_topology()}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
