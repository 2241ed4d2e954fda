"""Offline simulator: the project's own Table 3 and Figs. 13/14 on the real defaults, plus unit checks."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import scipy.linalg as sla

from gcs.control import model, topology
from gcs.offline import simulator as sim
from gcs.offline.table3 import run_table3
from gcs.scenario import runs
from gcs.scenario.config import (
    FIGURE_SCENARIOS,
    TABLE3_ROWS,
    Method,
    ScenarioConfig,
    ScenarioFileError,
    load_scenario,
    shipped_scenario,
)
from protocol.faults import FaultKind

NON_SATURATED = ("2&5", "1&6", "2&6")


@pytest.fixture(scope="module")
def table3() -> tuple[list[sim.BatchResult], dict[tuple[str, str], dict[str, Any]]]:
    batches, rows = run_table3()
    return batches, {(r["method"], r["scenario"]): r for r in rows}


@pytest.fixture(scope="module")
def figures() -> dict[str, tuple[sim.BatchResult, int]]:
    (batch,) = sim.run_scenarios([shipped_scenario(s) for s in FIGURE_SCENARIOS])
    return {run.scenario.name: (batch, i) for i, run in enumerate(batch.runs)}


def _cfg(**kw: Any) -> ScenarioConfig:
    return ScenarioConfig.model_validate({"name": "t", **kw})


# --- the claims on the project's Table 3 --------------------------------------------------------
def test_table3_has_twelve_rows_with_schema(table3: Any) -> None:
    batches, rows = table3
    assert len(batches) == 1 and len(batches[0].runs) == 12  # one vectorized loop
    assert {m for m, _ in rows} == {"FRFTC", "FLQR"}
    assert {s for _, s in rows} == {"2&5", "1&6", "2&6", "3&6", "1&3&6", "2&3&6"}
    keys = ["L_x", "L_z"] + [f"F{i}_{a}" for i in range(1, 5) for a in "xz"]
    b = batches[0]
    dt = b.t[1] - b.t[0]
    in_window = (b.t >= 20.0 - 1e-9) & (b.t < 40.0 - 1e-9)
    for i, run in enumerate(b.runs):
        r = rows[(run.method.value, run.scenario.name)]
        assert list(r["entries"]) == keys
        # each entry is int_20^40 e^2 dt of that UAV's axis, recomputed here from the error history
        expect = (b.err[in_window, i] ** 2).sum(axis=0) * dt  # (V, 2)
        np.testing.assert_allclose(list(r["entries"].values()), expect.ravel(), rtol=1e-9, atol=1e-12)
        assert r["ace"] == pytest.approx(float(expect.mean()), rel=1e-9)
        # the leader is not faulted and starts on its reference: zero columns, as in the paper
        assert r["entries"]["L_x"] < 1e-3 and r["entries"]["L_z"] < 1e-3


@pytest.mark.parametrize("method", ["FRFTC", "FLQR"])
def test_ending_in_full_graph_beats_ending_in_line(table3: Any, method: str) -> None:
    _, rows = table3
    assert rows[(method, "2&6")]["ace"] < rows[(method, "2&5")]["ace"]


@pytest.mark.parametrize("scenario", NON_SATURATED)
def test_frftc_beats_flqr_without_saturation(table3: Any, scenario: str) -> None:
    _, rows = table3
    assert rows[("FRFTC", scenario)]["ace"] < rows[("FLQR", scenario)]["ace"]


@pytest.mark.parametrize("scenario", ["1&6", "2&6", "3&6"])
def test_faulted_follower_one_has_the_largest_errors(table3: Any, scenario: str) -> None:
    """Ending on the full graph, every follower hears the leader: the faulty F1 stands out."""
    _, rows = table3
    e = rows[("FRFTC", scenario)]["entries"]
    f1 = e["F1_x"] + e["F1_z"]
    assert all(f1 > e[f"F{i}_x"] + e[f"F{i}_z"] for i in (2, 3, 4))


def test_line_propagates_the_fault_down_the_chain(table3: Any) -> None:
    """Ending on the line (2&5), FRFTC's F2..F4 follow the faulty F1 through their neighbour: their x
    errors grow along the chain, the paper's pattern (4.49 < 4.57 < 4.63 < 4.66). (FLQR's softer
    gain attenuates along the chain instead; the paper's FLQR row grows, 1.16 .. 1.18.)"""
    _, rows = table3
    e = rows[("FRFTC", "2&5")]["entries"]
    xs = [e[f"F{i}_x"] for i in (2, 3, 4)]
    assert xs == sorted(xs)
    assert min(xs) > 0.5 * e["F1_x"]


def test_saturation_makes_things_worse(table3: Any) -> None:
    _, rows = table3
    for m in ("FRFTC", "FLQR"):
        assert rows[(m, "1&3&6")]["ace"] > rows[(m, "1&6")]["ace"]
        assert rows[(m, "2&3&6")]["ace"] > rows[(m, "2&6")]["ace"]


def test_flqr_eps_min_is_min_over_visited_topologies(table3: Any) -> None:
    _, rows = table3
    lam_line = float(topology.line(4).eigenvalues().min())
    for s in ("2&5", "1&6"):
        assert rows[("FLQR", s)]["design"]["eps_min"] == pytest.approx(lam_line, rel=1e-9)
    assert rows[("FRFTC", "2&5")]["design"]["covers"] is True


def test_saturated_actuator_respects_bounds(table3: Any) -> None:
    batches, _ = table3
    b = batches[0]
    i = next(k for k, r in enumerate(b.runs) if r.scenario.name == "3&6" and r.method == Method.FRFTC)
    after = b.t[:-1] >= 20.0
    ua, uc = b.u_app[after, i, 1], b.u_cmd[after, i, 1]
    assert np.all(np.abs(ua[:, 0]) <= 45.0 + 1e-9) and np.all(np.abs(ua[:, 1]) <= 1.0 + 1e-9)
    assert np.max(np.abs(uc[:, 0])) > 45.0  # the thrust feedforward alone needs 10 w^2 R = 49 N
    assert np.allclose(b.u_app[after, i, 2], b.u_cmd[after, i, 2])  # follower 2 is not saturated


# --- Figs. 13 and 14 -----------------------------------------------------------------------------
def test_fig14_cut_restores_formation_nocut_diverges(figures: Any) -> None:
    b, i_cut = figures["fig14_cut"]
    _, i_no = figures["fig14_nocut"]
    final_cut = np.linalg.norm(b.err[-1, i_cut, 1:4], axis=-1)
    final_no = np.linalg.norm(b.err[-1, i_no, 1:4], axis=-1)
    assert np.all(final_cut < 2.0), final_cut
    assert np.all(final_no > 20.0), final_no
    at25 = round(25.0 / (b.t[1] - b.t[0]))
    assert np.all(final_cut < np.linalg.norm(b.err[at25, i_cut, 1:4], axis=-1))  # decays after the cut
    assert np.all(np.linalg.norm(b.err[-1, i_cut, 4]) > 100.0)  # the failed UAV itself is lost
    # failed UAV: zero thrust and sideslip after 20 s
    assert np.allclose(b.u_app[b.t[:-1] >= 20.0, i_cut, 4], 0.0)


def test_fig13_link_loss_follower_flies_feedforward_only(figures: Any) -> None:
    b, i = figures["fig13"]
    en = np.linalg.norm(b.err[:, i], axis=-1)
    k10, k40 = round(10.0 / (b.t[1] - b.t[0])), -1
    assert en[k40, 4] > 2.0 * en[k10, 4]  # UAV 4 drifts away without neighbours
    assert np.all(en[k40, 1:4] < 0.05)  # the others converge
    # u_4 = q = U vhat_4 ~ U v: the leader's own feedforward (it tracks its reference)
    late = b.t[:-1] >= 15.0
    assert np.allclose(b.u_cmd[late, i, 4], b.u_cmd[late, i, 0], atol=1e-3)


# --- simulator unit checks -----------------------------------------------------------------------
def test_no_fault_formation_converges_and_leader_tracks() -> None:
    cfg = _cfg(table2=[], methods=["FRFTC"], sim={"duration_s": 40.0, "window_s": [30.0, 40.0]})
    (b,) = sim.run_scenarios([cfg])
    e = np.linalg.norm(b.err[-1, 0], axis=-1)
    assert np.all(e < 1e-2)
    assert np.max(np.abs(b.err[:, 0, 0])) < 1e-3  # leader on its circle throughout
    r = b.row(0)
    assert r["ace"] < 1e-5 and r["entries"]["L_x"] < 1e-6  # converged: ~3e-7 m^2 s over [30, 40) s


def test_integral_ace_is_dt_independent() -> None:
    a = _cfg(table2=[1, 6], methods=["FRFTC"])
    f = _cfg(table2=[1, 6], methods=["FRFTC"], sim={"dt_s": 0.005})
    ra = sim.run_scenarios([a])[0].row(0)["ace"]
    rf = sim.run_scenarios([f])[0].row(0)["ace"]
    assert ra == pytest.approx(rf, rel=0.03)
    s = _cfg(table2=[1, 6], methods=["FRFTC"], sim={"l2": "sum"})
    assert sim.run_scenarios([s])[0].row(0)["ace"] == pytest.approx(ra / 0.01, rel=1e-6)


def test_observer_input_option_changes_result() -> None:
    """Constant fault mu = 0.1 on follower 1. Fed the applied input, the observers obey (14),
    delta+ = (Ad - Ld C) delta: exact (zero) estimates under the fault. Fed the command, the faulted
    follower's error obeys delta+ = (Ad - Ld C) delta + Bd (u_cmd - u_applied): the fault hides in its
    estimate, the law steers on a biased state, and its own x/z entries grow ~50-fold."""
    c = _cfg(table2=[1], methods=["FRFTC"], sim={"observer_input": "commanded"})
    a = _cfg(table2=[1], methods=["FRFTC"], sim={"observer_input": "applied"})
    (b,) = sim.run_scenarios([c, a])
    assert len(b.runs) == 2
    dt = c.sim.dt_s
    plant = model.paper_plant()
    Ad = sla.expm(plant.A * dt)
    aug = sla.expm(np.block([[plant.A, np.hstack([plant.B, b.runs[0].L])], [np.zeros((4, 8))]]) * dt)
    Bd, Ld = aug[:4, 4:6], aug[:4, 6:]
    F = Ad - Ld @ plant.C
    delta = b.xhat[:, 0] - b.x[:, 0]  # commanded run, (T+1, V, 4)
    pred = np.zeros_like(delta)
    for k in range(b.u_cmd.shape[0]):
        pred[k + 1] = pred[k] @ F.T + (b.u_cmd[k, 0] - b.u_app[k, 0]) @ Bd.T
    np.testing.assert_allclose(delta, pred, atol=1e-9)
    assert np.abs(delta[:, 1, 2]).max() > 0.2  # follower 1's speed estimate is off by > 0.2 m/s
    assert np.abs(delta[:, [0, 2, 3, 4]]).max() < 1e-9  # the unfaulted vehicles' estimates are exact
    assert np.abs(b.xhat[:, 1] - b.x[:, 1]).max() < 1e-9  # applied run: exact everywhere
    cmd, app = b.row(0), b.row(1)
    assert cmd["ace"] > 10.0 * app["ace"]
    e_c, e_a = cmd["entries"], app["entries"]
    for axis in "xz":
        assert e_c[f"F1_{axis}"] > 20.0 * e_a[f"F1_{axis}"]
        for i in (2, 3, 4):  # the others see follower 1 through the graph only: within 20 %
            assert e_c[f"F{i}_{axis}"] == pytest.approx(e_a[f"F{i}_{axis}"], rel=0.2)


def test_explicit_gains_override_synthesis() -> None:
    k = [[-1.0, 0.0, -5.0, 0.0], [0.0, -0.3, 0.0, -2.0]]
    cfg = _cfg(table2=[], methods=["FLQR"], control={"K": k})
    run = runs.prepare_run(cfg, Method.FLQR)
    assert np.allclose(run.K, k) and run.info["K_source"] == "config"


def test_scenario_schedule_mapping() -> None:
    s = runs.scenario_schedule(_cfg(table2=[2, 5]))
    assert s.topology_at(0.0).name == "full" and s.topology_at(10.0).name == "line"
    assert s.fault_of(1).kind == FaultKind.SINCOS and s.fault_of(1).start_s == 20.0
    assert s.fault_of(2).kind == FaultKind.NONE and s.fault_of(0).kind == FaultKind.NONE
    s = runs.scenario_schedule(_cfg(table2=[1, 3, 6], faults={"leader_faulted": True}))
    assert s.topology_at(0.0).name == "line" and s.topology_at(10.0).name == "full"
    assert {e.vehicle for e in s.saturations} == {0, 1} and s.fault_of(0).kind == FaultKind.CONSTANT
    s = runs.scenario_schedule(_cfg(table2=[4, 7], faults={"faulted_followers": [4], "cut_follower": 3}))
    assert s.fault_of(4).kind == FaultKind.FAILURE
    assert s.topology_at(30.0).isolated == frozenset({3, 4})


def test_batches_must_share_dt() -> None:
    a = runs.prepare_run(_cfg(table2=[1], methods=["FRFTC"]), Method.FRFTC)
    b = runs.prepare_run(_cfg(table2=[1], methods=["FRFTC"], sim={"dt_s": 0.02}), Method.FRFTC)
    with pytest.raises(ValueError, match="share"):
        sim.simulate([a, b])
    assert len(sim.run_scenarios([a.scenario, b.scenario])) == 2


# --- configuration ---------------------------------------------------------------------------------
@pytest.mark.parametrize("stem", TABLE3_ROWS + FIGURE_SCENARIOS)
def test_shipped_scenarios_load(stem: str) -> None:
    cfg = shipped_scenario(stem)
    assert cfg.sim.dt_s == 0.01 and cfg.sim.duration_s == 40.0
    assert cfg.control.omega_rad_s == pytest.approx(np.pi / 20)


def test_config_validation_messages(tmp_path: Any) -> None:
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\n[sim]\ndt_s = -1\n')
    with pytest.raises(ScenarioFileError, match=r"bad\.toml.*sim\.dt_s"):
        load_scenario(p)
    p.write_text('name = "x"\nbogus = 1\n')
    with pytest.raises(ScenarioFileError, match="bogus"):
        load_scenario(p)
    p.write_text('name = "x"\ntable2 = [5, 6]\n')
    with pytest.raises(ScenarioFileError, match="table2"):
        load_scenario(p)
    p.write_text('name = "x"\n[faults]\nfaulted_followers = [9]\n')
    with pytest.raises(ScenarioFileError, match="faulted follower 9"):
        load_scenario(p)
    p.write_text("name = \n")
    with pytest.raises(ScenarioFileError, match="TOML syntax"):
        load_scenario(p)
    with pytest.raises(ScenarioFileError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(Exception, match="frozen"):
        _cfg().name = "y"
