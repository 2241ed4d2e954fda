"""Benchmark: common-mode outages, live (``common_mode_outage``).

A 5-vehicle ``vehicle-sim`` fleet and ``gcs serve`` (security schema on, Zenoh off) as subprocesses on
loopback. For each process (the ground station, then the fleet) and each stall length (0.3, 0.6, 2 s):
SIGSTOP it for that long, SIGCONT, let the formation run 6 s, and read the service's JSONL event log for
what the schema decided meanwhile. Per stall: how many ``common_mode_outage`` decisions (goal: exactly
one), the length it reported against the stall's real length (the service's own catch-up after a stall
counts in), its ``source``, and the decisions that must not come of a stall (``link_lost``,
``isolate``, ``mode_change``: goal 0).
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import Any

from tests.bench_security_live import formation
from tests.live_helpers import Proc

STALLS_S = (0.3, 0.6, 2.0)
SETTLE_S = 10.0
AFTER_S = 6.0
WRONG = ("link_lost", "isolate", "mode_change")


def _events(log: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []


def _stall(proc: Proc, length_s: float) -> None:
    os.kill(proc.proc.pid, signal.SIGSTOP)
    try:
        time.sleep(length_s)
    finally:
        os.kill(proc.proc.pid, signal.SIGCONT)


def common_mode_outages() -> dict[str, Any]:
    out: dict[str, Any] = {}
    with formation("bench-outage-") as (gcs, fleet, _ctl, log):
        time.sleep(SETTLE_S)
        for name, proc in (("gcs", gcs), ("fleet", fleet)):
            for length in STALLS_S:
                before = len(_events(log))
                _stall(proc, length)
                time.sleep(AFTER_S)
                new = _events(log)[before:]
                outages = [e for e in new if e["kind"] == "common_mode_outage"]
                out[f"{name}_{length:g}s"] = {
                    "stall_s": length,
                    "outages": len(outages),
                    "source": [e["detail"].get("source") for e in outages],
                    "reported_s": [e["detail"].get("length_s") for e in outages],
                    "wrong_decisions": sum(1 for e in new if e["kind"] in WRONG),
                    "goal": "1 outage of the stalled process's source, 0 wrong decisions",
                }
    return out


def run() -> dict[str, Any]:
    return {"common_mode_outage": common_mode_outages()}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
