"""Benchmarks of the security schema (``run() -> dict``; not a test file).

* ``security_tick_us``: one :meth:`SecuritySchema.tick` with nothing changing (every link up, ACE
  under the threshold, armed and out of holdoff so the ACE rule is evaluated), per number of
  followers (5 and 100), median over repetitions, us;
* ``security_decision_ms``: the tick that loses one follower's link, on 100 followers: rewiring,
  the new Topology, its eigendecomposition and the decision, median of repetitions, ms. ``line``
  (the middle node, bridged; on 100 its spectrum leaves the interval, so a Resynthesize is built too)
  and ``full`` (4950 edges on 100); also on 4 followers (the paper's 5-vehicle formation).
"""

from __future__ import annotations

import statistics
import time
from typing import Any

from gcs.control.topology import full, line
from gcs.security import SecurityConfig, SecuritySchema, TickObs, VehicleObs


def _schema(base: Any) -> tuple[SecuritySchema, tuple[int, ...]]:
    followers = tuple(range(2, 2 + base.n))
    cfg = SecurityConfig(leader_sysid=1, follower_sysids=followers, base=base, lam_lo=0.1, lam_hi=5.5,
                         arm_after_s=0.0, ace_holdoff_s=0.0, ace_threshold=1e9)
    return SecuritySchema(cfg), (1, *followers)


def _vehicles(ids: tuple[int, ...], down: int | None = None) -> dict[int, VehicleObs]:
    return {x: VehicleObs(x, x != down, 0.0 if x != down else 1.6, x != down, (0.1, -0.2), 0.5) for x in ids}


def _tick_us(n: int, reps: int) -> float:
    s, ids = _schema(line(n))
    veh = _vehicles(ids)
    ticks = [TickObs(k * 0.02, veh, 0.25) for k in range(reps)]
    for o in ticks[:200]:  # warm-up
        s.tick(o)
    samples = []
    for o in ticks[200:]:
        t0 = time.perf_counter()
        d = s.tick(o)
        samples.append(time.perf_counter() - t0)
        assert not d
    return statistics.median(samples) * 1e6


def _decision_ms(base_fn: Any, n: int = 100, reps: int = 15) -> float:
    samples = []
    for _ in range(reps):
        s, ids = _schema(base_fn(n))
        s.tick(TickObs(0.0, _vehicles(ids)))
        lost = TickObs(0.02, _vehicles(ids, down=ids[1 + n // 2]))
        t0 = time.perf_counter()
        d = s.tick(lost)
        samples.append(time.perf_counter() - t0)
        assert len(d) == 1 and d[0].changed
    return statistics.median(samples) * 1e3


def run() -> dict[str, Any]:
    return {
        "security_tick_us": {"5": _tick_us(5, 20_000), "100": _tick_us(100, 5_000)},
        "security_decision_ms": {
            "line_4": _decision_ms(line, 4, 51), "full_4": _decision_ms(full, 4, 51),
            "line_100": _decision_ms(line), "full_100": _decision_ms(full),
        },
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
