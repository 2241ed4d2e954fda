"""The certificate, the law and the simulator agree: the closed loop keeps the H-infinity bound.

With zero initial errors, exact observers (fed the applied input) and an unfaulted leader on its
reference, the formation error obeys ``Phi' = (I (x) A + H (x) B K) Phi + (I (x) B_a) omega_a`` with
``omega_a = D_a^-1 (u_applied - u_cmd)`` (eq. 8/24). Diagonalizing H decouples it into the modes
``(A + lam_i B K, B_a, C)`` (Theorem 1), so for ANY fault signal, saturation included:

    sqrt(int |e|^2 dt / int |omega_a|^2 dt) <= max_i ||C (sI - A - lam_i B K)^-1 B_a||_inf  (fixed graph)
                                           <= gamma                                        (any switching
                                                                                            in the interval)

The second line is what the repaired LMI certifies (common Lyapunov matrix diag(P, P_o)). Random
fault levels, faulted followers, graph sizes and topologies; the simulator's sampled-data loop
(exact ZOH, dt = 0.01 s) is allowed 2 % over the continuous-time bound.
"""

from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.control import model, topology
from gcs.control.design.design_cache import default_design
from gcs.control.design.hinf import hinf_norm
from gcs.offline import simulator as sim
from gcs.scenario.config import ScenarioConfig
from protocol.faults import PAPER_INPUT_BOUNDS

SAMPLING_SLACK = 1.02
FAULT_SETS = ([1], [2], [3], [4], [1, 3], [2, 3])


def _run(table2: list[int], topo: str, n: int, followers: list[int], mu: tuple[float, float], amp: float,
         start_s: float, k: list[list[float]] | None = None) -> tuple[float, Any]:
    control = {} if k is None else {"K": k}
    cfg = ScenarioConfig.model_validate(
        {
            "name": "hinf",
            "table2": table2,
            "initial_topology": topo,
            "methods": ["FRFTC"],
            "control": control,
            "sim": {"duration_s": 20.0, "window_s": [0.0, 20.0], "observer_input": "applied"},
            "formation": {"n_followers": n, "initial_error": [0, 0, 0, 0]},
            "faults": {
                "faulted_followers": followers,
                "constant_mu": mu,
                "sincos_amplitude": amp,
                "start_s": start_s,
                "topology_event_s": 6.0,
            },
        }
    )
    (b,) = sim.run_scenarios([cfg])
    dt = cfg.sim.dt_s
    e = b.err[:-1, 0, 1:]  # followers' x/z errors, aligned with the held inputs
    w = (b.u_app[:, 0, 1:] - b.u_cmd[:, 0, 1:]) / np.asarray(PAPER_INPUT_BOUNDS)
    energy_w = float((w**2).sum() * dt)
    assert np.abs(b.err[:, 0, 0]).max() < 1e-3  # the leader is on its reference: e = Phi exactly
    # every drawn scenario excites the loop (mu >= 0.05, saturation of the 49 N feedforward): a
    # zero-energy run would make the bound hold trivially
    assert energy_w > 1e-6, energy_w
    return float(np.sqrt((e**2).sum() * dt / energy_w)), b.runs[0]


faults = st.fixed_dictionaries(
    {
        "table2": st.sampled_from(FAULT_SETS),
        "n": st.integers(2, 4),
        "followers_mask": st.integers(1, 15),
        "mu": st.tuples(st.floats(0.05, 1.0), st.floats(0.05, 1.0)),
        "amp": st.floats(0.05, 1.0),
        "start_s": st.floats(0.0, 8.0),
    }
)


def _followers(mask: int, n: int) -> list[int]:
    chosen = [i for i in range(1, n + 1) if mask >> (i - 1) & 1]
    return chosen or [1]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(f=faults, topo=st.sampled_from(["full", "line"]))
def test_fixed_graph_gain_below_the_modes_hinf_norm(f: dict[str, Any], topo: str) -> None:
    n = f["n"]
    ratio, run = _run(list(f["table2"]), topo, n, _followers(f["followers_mask"], n), f["mu"], f["amp"],
                      f["start_s"])
    plant = model.paper_plant()
    ba = model.fault_input_matrix(plant)
    lams = topology.preset(topo, n).eigenvalues()
    bound = max(hinf_norm(plant.A + lam * plant.B @ run.K, ba, plant.C) for lam in lams)
    assert ratio <= bound * SAMPLING_SLACK, (ratio, bound)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(f=faults, switch=st.sampled_from([5, 6]))
def test_switching_graphs_gain_below_certified_gamma(f: dict[str, Any], switch: int) -> None:
    n = f["n"]
    table2 = [*f["table2"], switch]
    ratio, run = _run(table2, "full" if switch == 5 else "line", n, _followers(f["followers_mask"], n),
                      f["mu"], f["amp"], f["start_s"])
    design, _ = default_design()
    assert np.allclose(run.K, design.K)  # the simulated gain is the certified one
    assert design.covers(topology.line(n).eigenvalues()) and design.covers(topology.full(n).eigenvalues())
    assert ratio <= design.gamma * SAMPLING_SLACK, (ratio, design.gamma)


def test_the_bound_is_not_vacuous() -> None:
    """The measured gain sits near the certified bound, and a weaker (uncertified) gain breaks it."""
    plant = model.paper_plant()
    ba = model.fault_input_matrix(plant)
    lams = topology.full(4).eigenvalues()
    ratio, run = _run([1], "full", 4, [1], (0.5, 0.5), 0.9, 1.0)
    bound = max(hinf_norm(plant.A + lam * plant.B @ run.K, ba, plant.C) for lam in lams)
    assert 0.2 * bound < ratio <= bound  # the fault excites the loop near its worst case
    weak = (0.05 * np.asarray(run.K)).tolist()
    weak_ratio, _ = _run([1], "full", 4, [1], (0.5, 0.5), 0.9, 1.0, k=weak)
    assert weak_ratio > bound * SAMPLING_SLACK
