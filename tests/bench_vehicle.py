"""Vehicle fleet benchmark (``make bench`` / ``python -m tests.bench_vehicle``); not a test module.

* ``vehicle_step_us``: one vehicle's 100 Hz tick (physics step plus its telemetry: default streams,
  50 Hz position/attitude/HUD, 1 Hz heartbeat/status, encoded once and handed to a null sender),
  measured in-process on :class:`vehicle_sim.endpoint.link.VehicleLink`: the mean thread CPU time (not wall
  time: on a shared machine, wall time also counts the neighbours' time slices) over 3000 ticks, in
  ``STEP_TRIALS`` trials; the figure is their median, with ``_min``/``_max``. The split:
  ``vehicle_step_physics_us`` (``SimVehicle.step``: autopilot, faults, RK4) and
  ``vehicle_step_telemetry_us`` (the rest: schedule, field functions, MAVLink packing, sending),
  medians too.
* ``vehicles_per_core``: the largest N for which ONE fleet process -- the real
  :class:`vehicle_sim.fleet.Fleet`: its asyncio loop and :class:`DeadlineScheduler`, one real UDP
  socket per vehicle on loopback, every vehicle streaming to a loopback sink -- passes a run of
  ``TRIAL_S`` (>= 3) seconds. The acceptance rule of a run: no step skipped, fewer than 1 % of the
  steps late (a step is late when it ends after the next step's deadline: it delays the next step
  by less than a period, none is lost) and >= 95 % of the expected steps done. One trial finds its
  N by stepping (x2 from ``n_start`` in the first trial, x1.25 from the previous trials' median
  after) to a passing and a failing N, then bisection to ~3 %; N is at most 254, the sysid limit of
  one fleet (``vehicles_per_core_capped``). ``VPC_TRIALS`` (>= 5) trials; the figure is their
  median, with ``_min``/``_max`` and every trial's N (a shared machine's neighbours move single
  trials by +-20 %; the median does not follow one lucky or unlucky trial).
* ``vehicles_per_core_at_goal``: one run at N = ``GOAL_N`` (100, the README's goal), pass or not;
  ``vehicles_per_core_cpu_bound`` = 100 x period / (its process CPU time per step done): how many
  vehicles a whole core would hold by CPU alone (``cpu_bound_n`` of each run likewise). On a loaded
  machine the late-step rule fails long before the CPU does (a process using 5 % of a core is still
  woken more than a period late), so read ``vehicles_per_core`` with ``vehicles_per_core_loadavg_1m``.
* At the median N (the passing run closest to it): ``vehicles_per_core_late_fraction``,
  ``vehicles_per_core_max_lag_ms``, and ``vehicles_per_core_cpu_s_per_s`` -- process CPU seconds
  (user + system) per wall second while the fleet runs, i.e. the share of one core used.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import statistics
import time
from collections.abc import Callable
from typing import Any

from protocol import mavlink as mav
from vehicle_sim.config import build_config
from vehicle_sim.endpoint.link import VehicleLink
from vehicle_sim.fleet import Fleet
from vehicle_sim.model.vehicle import SimVehicle, line_formation

LATE_FRACTION_MAX = 0.01
TRIAL_S = 3.0
#: One fleet process holds at most 254 vehicles (sysids 1..254; 255 is the GCS).
N_MAX = 254
STEP_TRIALS = 9
VPC_TRIALS = 5
#: The README's goal for vehicles_per_core; one run at this N is always made (its CPU share).
GOAL_N = 100


def _link(dt: float = 0.01) -> VehicleLink:
    cfg = build_config({"count": 1, "base_port": 0, "outs": []})
    vehicle = SimVehicle(1, initial=line_formation(1)[0])
    fleet = Fleet(cfg, vehicles=[vehicle])
    return VehicleLink(vehicle, home=mav.DEFAULT_HOME, stream_rates_hz=fleet.stream_rates(),
                       send=lambda _b, _a: None, outs=[("127.0.0.1", 9)], physics_dt_s=dt)


def measure_step_us(steps: int = 3000, dt: float = 0.01) -> float:
    """Mean tick (physics + telemetry) of one vehicle over ``steps`` ticks, after 100 warm-up ticks:
    this thread's CPU time (us), so that time the scheduler gives other processes is not counted."""
    link = _link(dt)
    for k in range(1, 101):  # warm-up
        link.tick(k * dt)
    t0 = time.thread_time()
    for k in range(101, 101 + steps):
        link.tick(k * dt)
    return (time.thread_time() - t0) / steps * 1e6


def measure_physics_us(steps: int = 3000, dt: float = 0.01) -> float:
    """Mean ``SimVehicle.step`` alone (autopilot, faults, RK4) over ``steps`` steps (us)."""
    vehicle = _link(dt).vehicle
    for k in range(1, 101):
        vehicle.step(k * dt, dt)
    t0 = time.thread_time()
    for k in range(101, 101 + steps):
        vehicle.step(k * dt, dt)
    return (time.thread_time() - t0) / steps * 1e6


def _spread(values: list[float], key: str, digits: int = 1) -> dict[str, Any]:
    return {key: round(statistics.median(values), digits), f"{key}_min": round(min(values), digits),
            f"{key}_max": round(max(values), digits)}


def step_figures(trials: int = STEP_TRIALS) -> dict[str, Any]:
    """vehicle_step_us (median, min, max over ``trials``) and its physics/telemetry split (medians)."""
    ticks, physics = [], []
    for _ in range(trials):
        ticks.append(measure_step_us())
        physics.append(measure_physics_us())
    out = _spread(ticks, "vehicle_step_us")
    out["vehicle_step_us_trials"] = trials
    out["vehicle_step_physics_us"] = round(statistics.median(physics), 1)
    out["vehicle_step_telemetry_us"] = round(statistics.median(ticks) - statistics.median(physics), 1)
    return out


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
        # vehicles one whole core holds at this cost per vehicle step (steps done, not expected)
        "cpu_bound_n": n / (cpu_s / max(1, stats.steps) * cfg.physics_hz) if cpu_s > 0 else None,
        "tx_msgs_per_s": sent / trial_s,
        "ok": stats.skipped_steps == 0 and late_frac < LATE_FRACTION_MAX
        and stats.steps >= 0.95 * trial_s * cfg.physics_hz,
    }


def find_capacity(run_one: Callable[[int], bool], n_start: int, factor: float, n_max: int = N_MAX,
                  budget_left: Callable[[], bool] = lambda: True) -> int:
    """The largest N that passes (0: not even 1): step by ``factor`` from ``n_start`` to a passing
    and a failing N, then bisect to ~3 % (``run_one(n)`` runs one trial of N vehicles)."""
    n = max(1, min(n_start, n_max))
    good, bad = 0, None
    if run_one(n):
        good = n
        while good < n_max and budget_left():
            n = min(max(good + 1, int(good * factor)), n_max)
            if not run_one(n):
                bad = n
                break
            good = n
    else:
        bad = n
        while bad > 1 and budget_left():
            n = max(1, min(bad - 1, int(bad / factor)))
            if run_one(n):
                good = n
                break
            bad = n
    if bad is not None:
        while bad - good > max(1, good // 32) and budget_left():  # ~3 % resolution
            mid = (good + bad) // 2
            if run_one(mid):
                good = mid
            else:
                bad = mid
    return good


def search_vehicles_per_core(trial_s: float = TRIAL_S, trials: int = VPC_TRIALS, budget_s: float = 240.0,
                             n_start: int = 8, n_max: int = N_MAX,
                             goal_n: int = GOAL_N) -> tuple[list[int], list[dict[str, Any]], dict[str, Any]]:
    """(every trial's N, every run, the run at ``goal_n``) -- see the module doc."""
    if trial_s < 3.0:
        raise ValueError(f"trial_s must be >= 3 s, got {trial_s}")
    t_start = time.monotonic()
    runs: list[dict[str, Any]] = []
    found: list[int] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:  # never read: the kernel drops
        sink.bind(("127.0.0.1", 0))
        port = sink.getsockname()[1]

        def budget_left() -> bool:
            return time.monotonic() - t_start + trial_s + 2.0 < budget_s

        def run_one(n: int) -> bool:
            r = trial(n, trial_s, port)
            r["trial"] = len(found) + 1
            runs.append(r)
            return bool(r["ok"])

        for i in range(trials):
            if i and not budget_left():
                break
            start = n_start if not found else int(statistics.median(found))
            found.append(find_capacity(run_one, start, 2.0 if not found else 1.25, n_max, budget_left))
        at_goal = trial(goal_n, trial_s, port)
    return found, runs, at_goal


def run() -> dict[str, Any]:
    out: dict[str, Any] = step_figures()
    load = [os.getloadavg()[0]]
    found, runs, at_goal = search_vehicles_per_core()
    load.append(os.getloadavg()[0])

    def _r(v: Any) -> Any:
        return round(v, 4) if isinstance(v, float) else v

    median_n = int(statistics.median(found))
    out.update({
        "vehicles_per_core": median_n,
        "vehicles_per_core_min": min(found),
        "vehicles_per_core_max": max(found),
        "vehicles_per_core_per_trial": found,
        "vehicles_per_core_capped": median_n >= N_MAX,  # True: the largest fleet one process can hold passed
        "vehicles_per_core_trial_s": TRIAL_S,
        "vehicles_per_core_rule": f"no skipped step, late < {LATE_FRACTION_MAX:.0%} of steps, >= 95 % of "
                                  f"steps done in {TRIAL_S:g} s; median of {len(found)} trials",
        "vehicles_per_core_runs": [{k: _r(v) for k, v in t.items()} for t in runs],
        "vehicles_per_core_loadavg_1m": [round(a, 2) for a in load],  # before, after: shared-machine load
    })
    # The late-step rule measures the machine's scheduling latency too: on a loaded machine a process
    # that uses 5 % of a core is still woken > 10 ms late. The CPU cost per step at N = GOAL_N gives
    # what one whole core would hold by CPU alone.
    out["vehicles_per_core_at_goal"] = {k: _r(v) for k, v in at_goal.items()}
    if at_goal["cpu_bound_n"] is not None:
        out["vehicles_per_core_cpu_bound"] = int(at_goal["cpu_bound_n"])
    passing = [r for r in runs if r["ok"]]
    if passing:
        at = min(passing, key=lambda r: (abs(r["n"] - median_n), -r["n"]))
        out["vehicles_per_core_late_fraction"] = _r(at["late_fraction"])
        out["vehicles_per_core_max_lag_ms"] = _r(at["max_lag_ms"])
        out["vehicles_per_core_cpu_s_per_s"] = _r(at["cpu_s_per_s"])
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
