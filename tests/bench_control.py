"""Benchmarks of the control core and the offline simulator (``run() -> dict``; not a test file).

* ``table3_runs_s``: the 12 Table 3 runs (6 rows x FRFTC/FLQR; scenario files, run set-up with the
  gains cached after a warm-up, one vectorized simulation; no plots), median of 3, one process;
* ``table3_simulate_s``: the simulation loop alone (4000 steps of dt = 0.01 s), median of 3;
* ``law_tick_s``: one consensus-law evaluation u = (H (x) K) Phi + q1 + U vhat for N followers on a
  line graph, H in the form ``graph_operator`` picks (dense up to 256 followers, CSR above for a
  sparse graph), median over repetitions; ``law_tick_dense_s`` / ``law_tick_sparse_s`` force one form.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse


def _median_time(fn: Callable[[], object], repeat: int) -> float:
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return float(statistics.median(samples))


def _law_ticks(
    sizes: tuple[int, ...] = (5, 100, 1000),
) -> tuple[dict[str, float], dict[str, float], dict[str, float]]:
    from gcs.control import topology
    from gcs.control.law import ConsensusLaw, graph_operator
    from gcs.control.model import paper_plant

    plant = paper_plant()
    k = np.array([[-14.0, -0.3, -44.0, 0.0], [0.0, -0.4, 0.0, -4.4]])
    u_ff = np.array([[-0.25, 0.0], [0.0, -0.006]])
    law = ConsensusLaw.build(plant, k, u_ff)
    rng = np.random.default_rng(0)
    auto: dict[str, float] = {}
    dense: dict[str, float] = {}
    sparse: dict[str, float] = {}
    for n in sizes:
        h_dense = topology.line(n).H()
        h_csr = scipy.sparse.csr_matrix(h_dense)
        h_auto = graph_operator(h_dense)
        xhat, xhat0 = rng.normal(size=(n, 4)), rng.normal(size=4)
        h = np.column_stack([np.arange(1, n + 1) * 10.0, np.arange(1, n + 1) * 10.0, np.zeros((n, 2))])
        vhat = rng.normal(size=(n, 2))
        q1 = np.zeros((n, 2))
        reps = 2000 if n <= 100 else 300
        for _ in range(20):  # warm-up
            law(h_dense, xhat, xhat0, h, vhat, q1=q1)
            law(h_csr, xhat, xhat0, h, vhat, q1=q1)
        dense[str(n)] = _median_time(lambda: law(h_dense, xhat, xhat0, h, vhat, q1=q1), reps)  # noqa: B023
        sparse[str(n)] = _median_time(lambda: law(h_csr, xhat, xhat0, h, vhat, q1=q1), reps)  # noqa: B023
        auto[str(n)] = _median_time(lambda: law(h_auto, xhat, xhat0, h, vhat, q1=q1), reps)  # noqa: B023
    return auto, dense, sparse


def run() -> dict[str, Any]:
    from gcs.offline import simulator as sim
    from gcs.offline.table3 import run_table3, table3_scenarios
    from gcs.scenario import runs

    run_table3()  # warm-up: imports, synthesis (cached), numpy paths
    table3_s = _median_time(run_table3, 3)
    setups = [runs.prepare_run(c, m) for c in table3_scenarios() for m in c.methods]
    simulate_s = _median_time(lambda: sim.simulate(setups), 3)
    auto, dense, sparse = _law_ticks()
    return {
        "table3_runs_s": table3_s,
        "table3_simulate_s": simulate_s,
        "law_tick_s": auto,
        "law_tick_dense_s": dense,
        "law_tick_sparse_s": sparse,
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
