"""Benchmark of the ground station's memory under a 20k/s garbage flood (``run() -> dict``; not a test).

Loopback only, bounded (~2 min). ``gcs serve`` flies a 5-vehicle fleet (real processes, as in
:mod:`tests.bench_gcs_rx`), first :data:`BASE_S` seconds without a flood, then :data:`FLOOD_S` seconds
while a flooder sends :data:`FLOOD_HZ` garbage datagrams/s. The ground station's resident memory
(``/proc/<pid>/status`` VmRSS) is sampled every second; each phase's growth rate is the least-squares
slope over its samples after :data:`WARMUP_S`, **extrapolated** to MB per hour (windows of 35 and 50 s,
not an hour). The stores of the run are bounded but fill up over a flight (the run record's ring: 12 kB/s
of 5 vehicles up to its 64 MB; the tick statistics: 30,000 ticks), so the figure to read is the
difference between the two phases: what the flood adds.

Figures: ``gcs_rss_growth_mb_per_h`` (under the flood), ``gcs_rss_growth_no_flood_mb_per_h`` (the same
flight before it), ``gcs_rss_start_mb`` / ``gcs_rss_end_mb``, ``gcs_rss_window_s``,
``gcs_rss_flood_sent_per_s``, ``gcs_rss_false_link_losses``, ``gcs_rss_load_avg_1m``.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

import numpy as np

from tests.bench_gcs_rx import FlownFleet
from tests.gcs_flood_helpers import flood_result, rss_mb, start_flood

FLOOD_HZ = 20_000.0
BASE_S = 45.0  # the same flight without a flood first: the growth of the bounded stores filling up
FLOOD_S = 60.0
WARMUP_S = 10.0


def _slope_mb_per_h(samples: list[tuple[float, float]]) -> float:
    if len(samples) < 5:
        raise RuntimeError(f"too few memory samples: {len(samples)}")
    t = np.array([s[0] for s in samples])
    m = np.array([s[1] for s in samples])
    return float(np.polyfit(t, m, 1)[0]) * 3600.0


def run() -> dict[str, Any]:
    ff = FlownFleet(duration_s=BASE_S + FLOOD_S + 10.0)
    try:
        t0 = time.monotonic()
        base: list[tuple[float, float]] = []
        while time.monotonic() - t0 < BASE_S:
            time.sleep(1.0)
            t = time.monotonic() - t0
            if t >= WARMUP_S:
                base.append((t, rss_mb(ff.gcs.proc.pid)))
        fl = start_flood(("127.0.0.1", ff.port), FLOOD_HZ, FLOOD_S)
        flood: list[tuple[float, float]] = []
        t1 = time.monotonic()
        while fl.poll() is None:
            time.sleep(1.0)
            if time.monotonic() - t1 >= WARMUP_S:
                flood.append((time.monotonic() - t0, rss_mb(ff.gcs.proc.pid)))
        sent = flood_result(fl, 30.0)
        ff.finish(60.0)
    finally:
        ff.close()
    return {
        "gcs_rss_growth_mb_per_h": round(_slope_mb_per_h(flood), 1),
        "gcs_rss_growth_no_flood_mb_per_h": round(_slope_mb_per_h(base), 1),
        "gcs_rss_start_mb": round(base[0][1], 1),
        "gcs_rss_end_mb": round(flood[-1][1], 1),
        "gcs_rss_window_s": round(flood[-1][0] - flood[0][0], 1),
        "gcs_rss_flood_sent_per_s": round(sent / FLOOD_S),
        "gcs_rss_false_link_losses": ff.losses(),
        "gcs_rss_load_avg_1m": round(os.getloadavg()[0], 2),
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
