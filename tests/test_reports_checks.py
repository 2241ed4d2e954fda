"""gcs.offline.checks: a gain is checked on every eigenvalue of H the scenario visits and on the
leader's lam = 1, in continuous time and as the sampled loop the simulation runs."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.control import model
from gcs.offline import checks
from gcs.offline.simulator import simulate_runs
from gcs.scenario.config import FIGURE_SCENARIOS, TABLE3_ROWS, ScenarioConfig, shipped_scenario
from gcs.scenario.runs import prepare_run, prepare_runs


def _explicit(k: list[list[float]], table2: list[int]) -> checks.StabilityReport:
    cfg = ScenarioConfig.model_validate(
        {"name": "explicit", "table2": table2, "methods": ["FRFTC"], "control": {"K": k}}
    )
    return checks.check_run(prepare_run(cfg, cfg.methods[0]))


@pytest.mark.parametrize("stem", TABLE3_ROWS + FIGURE_SCENARIOS)
def test_shipped_scenarios_pass(stem: str) -> None:
    cfg = shipped_scenario(stem)
    for m in cfg.methods:
        rep = checks.check_run(prepare_run(cfg, m))
        assert rep.stable, rep.message()
        assert rep.max_real_pole < -0.04  # FLQR's slowest pole is about -0.046 1/s on the line graph


def test_visited_spectra_and_the_leader() -> None:
    rep = _explicit([[-10, 0, -20, 0], [0, -0.3, 0, -1]], [5])  # full -> line at 10 s
    lams = sorted(round(m.lam, 3) for m in rep.modes)
    # leader 1; full(4): 1, 5; line(4): 0.121, 1, 2.347, 3.532 (each distinct eigenvalue once per graph)
    assert lams == [0.121, 1.0, 1.0, 1.0, 2.347, 3.532, 5.0]
    assert rep.modes[0].where == "the leader" and rep.stable


def test_sampled_loop_instability_is_caught() -> None:
    """Hurwitz in continuous time for every lam, yet the loop sampled at dt = 0.01 s diverges for
    the large eigenvalues (a velocity gain of 1000 puts a pole at -100 lam 1/s)."""
    rep = _explicit([[-10, 0, -1000, 0], [0, -0.3, 0, -1]], [5])
    assert all(m.max_real_pole < 0 for m in rep.modes)
    assert not rep.stable
    bad = {m.where for m in rep.failures()}
    assert "eigenvalue 2/4 of H on 'full'" in bad and "the leader" not in bad
    assert "spectral radius" in rep.message() and "lam = 5" in rep.message()


def test_a_gain_unstable_everywhere_names_the_leader_and_the_pole() -> None:
    rep = _explicit([[10, 0, 0, 0], [0, 10, 0, 0]], [1])
    assert rep.failures()[0].where == "the leader"
    plant = model.paper_plant()
    worst = max(np.linalg.eigvals(plant.A + plant.B @ np.array([[10, 0, 0, 0], [0, 10, 0, 0.0]])).real)
    assert f"pole {worst:+.4g}" in rep.message()


def test_run_checked_refuses_before_simulating_and_marks_divergence() -> None:
    cfg = ScenarioConfig.model_validate(
        {"name": "u", "table2": [1], "methods": ["FRFTC"], "control": {"K": [[10, 0, 0, 0], [0, 10, 0, 0]]}}
    )
    with pytest.raises(checks.UnstableGainError, match="the leader"):
        checks.run_checked([cfg])
    seen: list[str] = []
    batches, rows = checks.run_checked([cfg], seen.append, allow_unstable=True)
    assert any("warning" in s for s in seen)
    (row,) = rows
    assert row["ace"] is None and 0 < row["diverged_at_s"] < 5 and row["stability"]["stable"] is False
    (b,) = batches
    k = round(row["diverged_at_s"] / cfg.sim.dt_s)
    assert np.isnan(b.x[k:, 0]).all() and np.isfinite(b.x[: k - 10, 0]).all()


def test_a_stable_batch_does_not_diverge() -> None:
    (b,) = simulate_runs(prepare_runs([shipped_scenario("row_2_3_6")]))
    assert np.isnan(b.diverged_at_s).all()  # the saturated 2&3&6 errors grow, but stay far below the limit
