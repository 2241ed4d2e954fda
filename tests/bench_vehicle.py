"""Vehicle fleet benchmark (``make bench`` / ``python -m tests.bench_vehicle``); not a test module.

* ``vehicle_step_us``: one vehicle's 100 Hz tick (physics step plus its telemetry: default streams,
  50 Hz position/attitude/HUD, 1 Hz heartbeat/status, encoded once and handed to a null sender),
  averaged over 3000 ticks, measured in-process on :class:`vehicle_sim.link.VehicleLink`.
* ``vehicles_per_core``: the largest N for which ONE fleet process -- the real
  :class:`vehicle_sim.fleet.Fleet`: its asyncio loop and :class:`DeadlineScheduler`, one real UDP
  socket per vehicle on loopback, every vehicle streaming to a loopback sink -- keeps 100 Hz
  physics and 50 Hz telemetry for ``trial_s`` (>= 3) seconds with fewer than 1 % late steps (a
  step is late when it ends after the next step's deadline), none skipped, and >= 95 % of the
  expected steps done (N is at most 254, the sysid limit of one fleet; ``vehicles_per_core_capped``
  says that limit was reached). N is searched by doubling from ``n_start``, then bisection, within
  ``budget_s``; the chosen N is then run once more and must pass again (a noisy neighbour on a
  shared machine can make one trial pass by luck, rarely two).
* At the chosen N: ``vehicles_per_core_late_fraction``, ``vehicles_per_core_max_lag_ms``, and
  ``vehicles_per_core_cpu_s_per_s`` -- process CPU seconds (user + system) per wall second while
  the fleet runs (from the fleet's ready callback to its stop), i.e. the share of one core used.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
from typing import Any

from protocol import mavlink as mav
from vehicle_sim.config import build_config
from vehicle_sim.fleet import Fleet
from vehicle_sim.link import VehicleLink
from vehicle_sim.vehicle import SimVehicle, line_formation

LATE_FRACTION_MAX = 0.01
TRIAL_S = 3.0
#: One fleet process holds at most 254 vehicles (sysids 1..254; 255 is the GCS).
N_MAX = 254


def measure_step_us(steps: int = 3000, dt: float = 0.01) -> float:
    cfg = build_config({"count": 1, "base_port": 0, "outs": []})
    vehicle = SimVehicle(1, initial=line_formation(1)[0])
    fleet = Fleet(cfg, vehicles=[vehicle])
    link = VehicleLink(vehicle, home=mav.DEFAULT_HOME, stream_rates_hz=fleet.stream_rates(),
                       send=lambda _b, _a: None, outs=[("127.0.0.1", 9)], physics_dt_s=dt)
    for k in range(1, 101):  # warm-up
        link.tick(k * dt)
    t0 = time.perf_counter()
    for k in range(101, 101 + steps):
        link.tick(k * dt)
    return (time.perf_counter() - t0) / steps * 1e6


def trial(n: int, trial_s: float, sink_port: int) -> dict[str, Any]:
    """Run N vehicles for trial_s seconds in this process; the real scheduler's statistics."""
    cfg = build_config({"count": n, "base_port": 0, "outs": [f"127.0.0.1:{sink_port}"],
                        "duration_s": trial_s})
    mark: dict[str, float] = {}

    def on_ready(_fleet: Fleet) -> None:
        mark["cpu"], mark["wall"] = time.process_time(), time.perf_counter()

    stats = asyncio.run(Fleet(cfg).run(on_ready=on_ready))
    cpu_s, wall_s = time.process_time() - mark["cpu"], time.perf_counter() - mark["wall"]
    sent = sum(v.tx_messages for v in stats.vehicles.values())
    late_frac = stats.late_steps / max(1, stats.steps)
    return {
        "n": n,
        "steps": stats.steps,
        "late_steps": stats.late_steps,
        "skipped_steps": stats.skipped_steps,
        "late_fraction": late_frac,
        "max_lag_ms": stats.max_lag_s * 1e3,
        "cpu_s_per_s": cpu_s / wall_s,
        "tx_msgs_per_s": sent / trial_s,
        "ok": stats.skipped_steps == 0 and late_frac < LATE_FRACTION_MAX
        and stats.steps >= 0.95 * trial_s * cfg.physics_hz,
    }


def search_vehicles_per_core(trial_s: float = TRIAL_S, budget_s: float = 90.0, n_start: int = 8,
                             n_max: int = N_MAX) -> tuple[int, list[dict[str, Any]], dict[str, Any] | None]:
    """(N, every trial, the confirming trial at N) -- see the module doc."""
    if trial_s < 3.0:
        raise ValueError(f"trial_s must be >= 3 s, got {trial_s}")
    t_start = time.monotonic()
    trials: list[dict[str, Any]] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:  # never read: the kernel drops
        sink.bind(("127.0.0.1", 0))
        port = sink.getsockname()[1]

        def budget_left() -> bool:
            return time.monotonic() - t_start + trial_s + 2.0 < budget_s

        def run_one(n: int) -> bool:
            r = trial(n, trial_s, port)
            trials.append(r)
            return bool(r["ok"])

        good, bad = 0, None
        n = min(n_start, n_max)
        while budget_left():
            if not run_one(n):
                bad = n
                break
            good = n
            if n >= n_max:
                break
            n = min(2 * n, n_max)
        if bad is not None:
            while bad - good > max(1, good // 32) and budget_left():  # ~3 % resolution
                mid = (good + bad) // 2
                if run_one(mid):
                    good = mid
                else:
                    bad = mid
        confirm = None
        while good > 0:  # confirm the chosen N once more; step down if it does not hold
            confirm = trial(good, trial_s, port)
            trials.append(confirm)
            if confirm["ok"] or not budget_left():
                break
            good = min(good * 9 // 10, good - 1) if good > 1 else 0
    return good, trials, confirm if confirm is not None and confirm["ok"] else None


def run() -> dict[str, Any]:
    step_us = measure_step_us()
    n, trials, confirm = search_vehicles_per_core()

    def _r(v: Any) -> Any:
        return round(v, 4) if isinstance(v, float) else v

    out: dict[str, Any] = {
        "vehicle_step_us": round(step_us, 1),
        "vehicles_per_core": n,
        "vehicles_per_core_capped": n >= N_MAX,  # True: the largest fleet one process can hold passed
        "vehicles_per_core_trial_s": TRIAL_S,
        "vehicles_per_core_trials": [{k: _r(v) for k, v in t.items()} for t in trials],
    }
    if confirm is not None:
        out["vehicles_per_core_late_fraction"] = _r(confirm["late_fraction"])
        out["vehicles_per_core_max_lag_ms"] = _r(confirm["max_lag_ms"])
        out["vehicles_per_core_cpu_s_per_s"] = _r(confirm["cpu_s_per_s"])
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
