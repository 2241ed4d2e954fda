"""Benchmark of the FRFTC synthesis (not a pytest module: no test_ functions).

``run()`` returns {"synthesis_s": median wall time of synthesize_frftc after warm-up (5 repeats)}.
"""

from __future__ import annotations

import statistics
import time

from gcs.control.design.frftc_lmi import synthesize_frftc
from gcs.control.design.luenberger import observer_gain
from gcs.control.model import paper_plant


def run(repeats: int = 5) -> dict[str, float]:
    plant = paper_plant()
    L = observer_gain(plant).L
    warm = synthesize_frftc(plant, L)  # builds and caches the cvxpy problem
    if warm.status != "optimal":
        raise RuntimeError(f"synthesis failed during warm-up: {warm.status}")
    walls: list[float] = []
    solves: list[float] = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        d = synthesize_frftc(plant, L)
        walls.append(time.perf_counter() - t0)
        solves.append(d.stats.solve_time_s)
    return {
        "synthesis_s": statistics.median(walls),
        "solver_solve_s": statistics.median(solves),
        "gamma": float(warm.gamma),
    }


if __name__ == "__main__":
    print(run())
