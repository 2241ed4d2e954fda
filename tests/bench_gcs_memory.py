"""Benchmark of the ground station's memory under a 20k/s garbage flood (``run() -> dict``; not a test).

Loopback only, bounded (~100 s). ``gcs serve`` flies a 5-vehicle fleet (real processes, as in
:mod:`tests.bench_gcs_rx`) while a flooder sends :data:`FLOOD_HZ` garbage datagrams/s for
:data:`FLOOD_S` seconds. The ground station's resident memory (``/proc/<pid>/status`` VmRSS) is sampled
every second; the growth rate is the least-squares slope over the samples after :data:`WARMUP_S`
(start-up and the receive queues filling), **extrapolated** to MB per hour: the window is
:data:`FLOOD_S` - :data:`WARMUP_S` seconds, not an hour.

Figures: ``gcs_rss_growth_mb_per_h`` (target ~0), ``gcs_rss_start_mb`` / ``gcs_rss_end_mb`` (first and
last sample of the fitted window), ``gcs_rss_window_s``, ``gcs_rss_flood_sent_per_s``,
``gcs_rss_false_link_losses``, ``gcs_rss_load_avg_1m``.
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
FLOOD_S = 90.0
WARMUP_S = 20.0


def run() -> dict[str, Any]:
    ff = FlownFleet(duration_s=FLOOD_S + 10.0)
    try:
        time.sleep(2.0)
        fl = start_flood(("127.0.0.1", ff.port), FLOOD_HZ, FLOOD_S)
        t0 = time.monotonic()
        samples: list[tuple[float, float]] = []
        while fl.poll() is None:
            time.sleep(1.0)
            samples.append((time.monotonic() - t0, rss_mb(ff.gcs.proc.pid)))
        sent = flood_result(fl, 30.0)
        ff.finish(60.0)
    finally:
        ff.close()
    fit = [(t, m) for t, m in samples if t >= WARMUP_S]
    if len(fit) < 5:
        raise RuntimeError(f"too few memory samples after the warm-up: {len(fit)}")
    t = np.array([s[0] for s in fit])
    m = np.array([s[1] for s in fit])
    slope_mb_s = float(np.polyfit(t, m, 1)[0])
    return {
        "gcs_rss_growth_mb_per_h": round(slope_mb_s * 3600.0, 1),
        "gcs_rss_start_mb": round(float(m[0]), 1),
        "gcs_rss_end_mb": round(float(m[-1]), 1),
        "gcs_rss_window_s": round(float(t[-1] - t[0]), 1),
        "gcs_rss_flood_sent_per_s": round(sent / FLOOD_S),
        "gcs_rss_false_link_losses": ff.losses(),
        "gcs_rss_load_avg_1m": round(os.getloadavg()[0], 2),
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
