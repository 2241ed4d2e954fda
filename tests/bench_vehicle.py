"""Vehicle fleet benchmark (``make bench`` / ``python -m tests.bench_vehicle``); not a test module.

* ``vehicle_step_us``: one vehicle's physics step plus its telemetry encoding (default streams:
  50 Hz position/attitude/HUD, 1 Hz heartbeat/status, to one destination), per 100 Hz step,
  measured in-process on :class:`vehicle_sim.endpoint.VehicleLink` with a null sender.
* ``vehicles_per_core``: the largest N for which ONE fleet process (real asyncio loop, real UDP
  sockets on loopback, telemetry sent to a loopback sink) keeps 100 Hz physics and 50 Hz telemetry
  for ``trial_s`` seconds with fewer than 1 % late steps and none skipped. N is searched by
  doubling, then bisection, within ``budget_s`` seconds in total.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
from typing import Any

from protocol import mavlink as pm
from vehicle_sim.config import build_config
from vehicle_sim.endpoint import Fleet, VehicleLink
from vehicle_sim.vehicle import SimVehicle, line_formation

LATE_FRACTION_MAX = 0.01


def measure_step_us(steps: int = 3000, dt: float = 0.01) -> float:
    cfg = build_config({"count": 1, "base_port": 0, "outs": []})
    vehicle = SimVehicle(1, initial=line_formation(1)[0])
    fleet = Fleet(cfg, vehicles=[vehicle])
    link = VehicleLink(vehicle, home=pm.DEFAULT_HOME, stream_rates_hz=fleet.stream_rates(),
                       send=lambda _b, _a: None, outs=[("127.0.0.1", 9)], physics_dt_s=dt)
    for k in range(1, 101):  # warm-up
        link.tick(k * dt)
    t0 = time.perf_counter()
    for k in range(101, 101 + steps):
        link.tick(k * dt)
    return (time.perf_counter() - t0) / steps * 1e6


def trial(n: int, trial_s: float, sink_port: int) -> dict[str, Any]:
    """Run N vehicles for trial_s seconds in this process; scheduler statistics."""
    cfg = build_config({"count": n, "base_port": 0, "outs": [f"127.0.0.1:{sink_port}"],
                        "duration_s": trial_s})
    stats = asyncio.run(Fleet(cfg).run())
    sent = sum(v.tx_messages for v in stats.vehicles.values())
    late_frac = stats.late_steps / max(1, stats.steps)
    return {
        "n": n,
        "steps": stats.steps,
        "late_steps": stats.late_steps,
        "skipped_steps": stats.skipped_steps,
        "late_fraction": late_frac,
        "tx_msgs_per_s": sent / trial_s,
        "ok": stats.skipped_steps == 0 and late_frac < LATE_FRACTION_MAX
        and stats.steps >= 0.95 * trial_s * cfg.physics_hz,
    }


def search_vehicles_per_core(trial_s: float = 2.5, budget_s: float = 55.0,
                             n_max: int = 1024) -> tuple[int, list[dict[str, Any]]]:
    t_start = time.monotonic()
    trials: list[dict[str, Any]] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:  # never read: the kernel drops
        sink.bind(("127.0.0.1", 0))
        port = sink.getsockname()[1]

        def budget_left() -> bool:
            return time.monotonic() - t_start + trial_s + 1.0 < budget_s

        good, bad = 0, None
        n = 1
        while n <= n_max and budget_left():
            r = trial(n, trial_s, port)
            trials.append(r)
            if not r["ok"]:
                bad = n
                break
            good = n
            n *= 2
        if bad is not None:
            while bad - good > 1 and budget_left():
                mid = (good + bad) // 2
                r = trial(mid, trial_s, port)
                trials.append(r)
                if r["ok"]:
                    good = mid
                else:
                    bad = mid
    return good, trials


def run() -> dict[str, Any]:
    step_us = measure_step_us()
    n, trials = search_vehicles_per_core()
    return {
        "vehicle_step_us": round(step_us, 1),
        "vehicles_per_core": n,
        "vehicles_per_core_trials": [
            {k: (round(v, 4) if isinstance(v, float) else v) for k, v in t.items()} for t in trials
        ],
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
