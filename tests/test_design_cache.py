"""The design cache: immutable shared designs, thread-safe synthesis, failed designs never simulated."""

from __future__ import annotations

import dataclasses
import threading
from typing import Any

import cvxpy as cp
import numpy as np
import pytest

from gcs.control.design import frftc_lmi
from gcs.control.design.design_cache import (
    DesignCache,
    cached_flqr_design,
    cached_frftc_design,
    cached_observer_design,
    default_design,
)
from gcs.control.design.designs import DesignError
from gcs.control.design.gain_bound import GainBound
from gcs.control.design.regulator import leader_reference
from gcs.control.model import paper_plant
from gcs.control.topology import line
from gcs.scenario import runs
from gcs.scenario.config import Method, ScenarioConfig

PLANT = paper_plant()


def test_cached_designs_are_read_only_and_shared() -> None:
    design, obs = default_design()
    again, obs_again = default_design(paper_plant())  # an equal plant, another object
    assert again is design and obs_again is obs
    flqr = cached_flqr_design(PLANT, float(line(4).eigenvalues()[0]))
    ref = leader_reference(PLANT, np.pi / 20)
    arrays = [design.K, design.Y, design.W, design.Y_o, design.L, obs.L, flqr.K, flqr.Q, ref.X, ref.U]
    for a in arrays:
        before = a.copy()
        with pytest.raises(ValueError, match="read-only"):
            a[0, 0] = 1.0
        np.testing.assert_array_equal(a, before)
    with pytest.raises(dataclasses.FrozenInstanceError):
        design.K = np.zeros((2, 4))  # type: ignore[misc]
    # the simulator flies the cached gain itself: it cannot be altered through a run either
    run = runs.prepare_run(ScenarioConfig.model_validate({"name": "t", "table2": [1]}), Method.FRFTC)
    assert run.K is design.K and not run.K.flags.writeable


def test_cache_keys_on_every_input() -> None:
    obs = cached_observer_design(PLANT)
    d1 = cached_frftc_design(PLANT, obs.L, (0.1, 5.5))
    assert cached_frftc_design(PLANT, np.array(obs.L), (0.1, 5.5)) is d1  # equal numbers, same design
    d2 = cached_frftc_design(PLANT, obs.L, (0.2, 5.5))
    assert d2 is not d1 and d2.lambda_interval == (0.2, 5.5) and d2.ok
    d3 = cached_frftc_design(PLANT, obs.L, (0.1, 5.5), GainBound.disk_from_rates(0.1, 30.0))
    assert d3 is not d1 and d3.gain_bound.center + d3.gain_bound.radius == pytest.approx(30.0)
    other = cached_observer_design(PLANT, [-2.0, -2.5, -3.0, -3.5])
    assert other is not obs and not np.allclose(other.L, obs.L)


def test_cache_is_bounded_lru_and_hands_one_object_to_racing_threads() -> None:
    cache = DesignCache(maxsize=2)
    calls: list[str] = []

    def make(tag: str) -> Any:
        calls.append(tag)
        return object()

    a = cache.get("a", lambda: make("a"))
    cache.get("b", lambda: make("b"))
    assert cache.get("a", lambda: make("a2")) is a  # hit: "a" is now the most recent
    cache.get("c", lambda: make("c"))  # evicts "b"
    assert len(cache) == 2 and calls == ["a", "b", "c"]
    cache.get("b", lambda: make("b2"))
    assert calls[-1] == "b2"
    # threads racing on one missing key all get the first stored object
    race = DesignCache()
    gate = threading.Barrier(4)
    got: list[object] = []

    def worker() -> None:
        gate.wait()
        got.append(race.get("k", object))

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=10)
    assert len(got) == 4 and all(g is got[0] for g in got)
    with pytest.raises(ValueError, match="maxsize"):
        DesignCache(0)


def test_synthesis_in_worker_threads_matches_serial() -> None:
    """The live service re-synthesizes in a worker thread while others synthesize or fly a cached
    design: every concurrent result equals the serial one for its own inputs."""
    L = cached_observer_design(PLANT).L
    intervals = [(0.1, 5.5), (0.2, 5.0), (0.15, 4.0), (0.3, 5.5)]
    serial = {iv: frftc_lmi.synthesize_frftc(PLANT, L, iv) for iv in intervals}
    flying = default_design()[0]
    k_before = flying.K.copy()
    results: dict[tuple[tuple[float, float], int], Any] = {}
    errors: list[BaseException] = []
    gate = threading.Barrier(len(intervals))

    def worker(iv: tuple[float, float]) -> None:
        try:
            gate.wait(timeout=30)
            for rnd in range(3):
                results[(iv, rnd)] = frftc_lmi.synthesize_frftc(PLANT, L, iv)
        except BaseException as exc:  # surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(iv,)) for iv in intervals]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors, errors
    assert len(results) == 3 * len(intervals)
    for (iv, _), d in results.items():
        ref = serial[iv]
        assert d.status == "optimal" and d.ok and d.lambda_interval == iv
        assert d.gamma == pytest.approx(ref.gamma, rel=1e-9)
        np.testing.assert_allclose(d.K, ref.K, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(flying.K, k_before)


def test_non_dpp_problem_raises_even_under_python_O(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cp.Problem, "is_dpp", lambda self, context="dcp": False)
    with pytest.raises(RuntimeError, match="not DPP"):
        frftc_lmi._build_frftc_problem(4, 2, 2, 2, "disk")


def test_failed_designs_are_never_simulated() -> None:
    # A Riccati solve that fails (eps_min far below the plant's scale) yields NaN gains: refused.
    failed = cached_flqr_design(PLANT, 1e-20)
    assert failed.status.startswith("riccati_failed") and np.isnan(failed.K).all() and not failed.ok
    with pytest.raises(DesignError, match=r"FLQR design failed.*riccati_failed"):
        runs._flqr_gain(1e-20)
    # An interval the default disk cannot certify: the FRFTC run is refused, naming the interval.
    cfg = ScenarioConfig.model_validate({"name": "t", "control": {"lambda_interval": [0.01, 50.0]}})
    with pytest.raises(DesignError, match=r"FRFTC synthesis failed on lambda in \[0.01, 50\]"):
        runs.prepare_run(cfg, Method.FRFTC)
    k, info = runs._flqr_gain(0.12)
    assert np.all(np.isfinite(k)) and info == {"eps_min": 0.12}
