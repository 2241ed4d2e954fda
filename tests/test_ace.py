"""ACE (39): squared L2 norms over a window, Table 3's mean, the sliding window."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gcs.control.ace import SlidingAce, ace_value, l2_entries, sample_weights
from gcs.control.checks import DimensionError


def test_table3_ace_is_mean_of_ten_entries() -> None:
    frftc_25 = np.array([0, 0, 4.49, 0.14, 4.57, 0.14, 4.63, 0.14, 4.66, 0.14]).reshape(5, 2)
    flqr_25 = np.array([0, 0, 1.16, 6.30, 1.17, 6.40, 1.18, 6.47, 1.18, 6.51]).reshape(5, 2)
    assert ace_value(frftc_25) == pytest.approx(1.89, abs=0.02)
    assert ace_value(flqr_25) == pytest.approx(3.04, abs=0.005)


def test_integral_vs_sum_and_window() -> None:
    dt = 0.01
    t = np.arange(4001) * dt
    err = np.zeros((t.size, 2, 2))
    err[:, 1, 0] = 2.0  # 2 m constant x error of vehicle 1
    integ = l2_entries(t, err, (20.0, 40.0), "integral")
    summ = l2_entries(t, err, (20.0, 40.0), "sum")
    assert integ[1, 0] == pytest.approx(4.0 * 20.0)
    assert summ[1, 0] == pytest.approx(4.0 * 2000)
    assert np.all(integ[0] == 0) and integ[1, 1] == 0
    # dt independence of the integral mode
    t2 = np.arange(2001) * 0.02
    e2 = np.zeros((t2.size, 2, 2))
    e2[:, 1, 0] = 2.0
    assert l2_entries(t2, e2, (20, 40))[1, 0] == pytest.approx(integ[1, 0])
    with pytest.raises(ValueError):
        l2_entries(t, err, (30.0, 20.0))
    with pytest.raises(ValueError):
        l2_entries(t, err, mode="max")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        sample_weights([0.0, 0.0, 1.0])


def test_batch_axes() -> None:
    t = np.arange(101) * 0.1
    err = np.random.default_rng(0).normal(size=(101, 3, 5, 2))
    e = l2_entries(t, err, (2.0, 8.0))
    assert e.shape == (3, 5, 2)
    assert ace_value(e).shape == (3,)
    assert np.allclose(e[1], l2_entries(t, err[:, 1], (2.0, 8.0)))


@settings(max_examples=50, deadline=None)
@given(
    err=arrays(np.float64, (60, 3, 2), elements=st.floats(-1e3, 1e3)),
    mode=st.sampled_from(["integral", "sum"]),
)
def test_ace_nonnegative_and_zero_for_perfect_formation(err: np.ndarray, mode: str) -> None:
    t = np.arange(60) * 0.05
    e = l2_entries(t, err, (0.5, 2.5), mode)  # type: ignore[arg-type]
    assert np.all(e >= 0) and ace_value(e) >= 0
    assert ace_value(l2_entries(t, np.zeros_like(err), (0.5, 2.5), mode)) == 0.0  # type: ignore[arg-type]
    s = SlidingAce(1.0, 3, mode, first_dt_s=0.05)  # type: ignore[arg-type]
    z = SlidingAce(1.0, 3, mode)  # type: ignore[arg-type]
    for k in range(60):
        s.push(t[k], err[k])
        z.push(t[k], np.zeros((3, 2)))
        assert s.value() >= 0.0
        assert z.value() == 0.0


def test_sliding_matches_batch_on_uniform_grid() -> None:
    rng = np.random.default_rng(5)
    dt = 0.02
    t = np.arange(1000) * dt
    err = rng.normal(size=(1000, 5, 2))
    s = SlidingAce(4.0, 5, "integral", first_dt_s=dt)
    for k in range(1000):
        s.push(t[k], err[k])
    # the window (t_end - 4, t_end] holds the last 200 samples, each weighing dt
    expect = (err[-200:] ** 2).sum(axis=0) * dt
    assert np.allclose(s.entries(), expect)
    assert s.value() == pytest.approx(float(expect.mean()))
    assert len(s) == 200


def test_sliding_bounded_memory_and_validation() -> None:
    s = SlidingAce(1e6, 1, "sum", max_samples=50)
    for k in range(500):
        s.push(float(k), np.ones((1, 2)))
    assert len(s) == 50
    assert s.value() == pytest.approx(50.0)
    with pytest.raises(ValueError, match="increase"):
        s.push(10.0, np.ones((1, 2)))
    with pytest.raises(DimensionError, match=r"err: expected shape \(1, 2\), got \(2, 2\)"):
        s.push(1000.0, np.ones((2, 2)))
    with pytest.raises(ValueError):
        SlidingAce(0.0, 1)
    s.reset()
    assert s.value() == 0.0 and len(s) == 0


def test_sliding_no_drift_after_many_pushes() -> None:
    s = SlidingAce(0.5, 2, "integral", first_dt_s=0.01)
    rng = np.random.default_rng(6)
    for k in range(20000):
        s.push(k * 0.01, rng.normal(size=(2, 2)) * (1e3 if k < 10000 else 0.0))
    assert s.value() == 0.0 or s.value() < 1e-9
