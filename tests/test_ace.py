"""ACE (39): squared L2 norms over a window, Table 3's mean, the sliding window."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gcs.control.ace import SlidingAce, ace_value, l2_entries, sample_weights
from gcs.control.checks import DimensionError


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


def _brute_l2(t: np.ndarray, err: np.ndarray, window: tuple[float, float], mode: str) -> np.ndarray:
    """sum_k w_k e_k^2 over t0 <= t_k < t1, one sample at a time (w_k = t_{k+1} - t_k, or 1)."""
    out = np.zeros(err.shape[1:])
    for k in range(t.size):
        if window[0] - 1e-9 <= t[k] < window[1] - 1e-9:
            w = 1.0 if mode == "sum" else (t[k + 1] - t[k] if k + 1 < t.size else t[k] - t[k - 1])
            out += w * err[k] ** 2
    return out


@settings(max_examples=50, deadline=None)
@given(
    err=arrays(np.float64, (60, 3, 2), elements=st.floats(-1e3, 1e3)),
    mode=st.sampled_from(["integral", "sum"]),
)
def test_l2_entries_are_the_windowed_sum_of_squares(err: np.ndarray, mode: str) -> None:
    t = np.arange(60) * 0.05
    e = l2_entries(t, err, (0.5, 2.5), mode)  # type: ignore[arg-type]
    np.testing.assert_allclose(e, _brute_l2(t, err, (0.5, 2.5), mode), rtol=1e-12, atol=1e-12)
    assert ace_value(l2_entries(t, np.zeros_like(err), (0.5, 2.5), mode)) == 0.0  # type: ignore[arg-type]


# Magnitudes that make a running sum cancel: large samples that later leave the window next to
# small ones that stay (the round-off of the large ones is what could drive an entry negative).
_MIXED = st.one_of(st.just(0.0), st.floats(-1e-3, 1e-3), st.floats(-1.0, 1.0), st.floats(-1e6, 1e6))


@settings(max_examples=200, deadline=None)
@given(err=arrays(np.float64, (80, 2, 2), elements=_MIXED), mode=st.sampled_from(["integral", "sum"]))
def test_sliding_ace_is_never_negative_and_is_the_exact_window_sum(err: np.ndarray, mode: str) -> None:
    """The unclamped running sums: never below 0, and within round-off of the exact (fsum) sum of the
    window (t - W, t]; round-off bounded by eps x operations x the largest sum since a re-sum."""
    dt, window = 0.05, 1.0
    t = np.arange(80) * dt
    s = SlidingAce(window, 2, mode, first_dt_s=dt)  # type: ignore[arg-type]
    w = np.ones(80) if mode == "sum" else np.append(dt, np.diff(t))  # the class's own hold intervals
    contrib = w[:, None, None] * err * err
    eps = np.finfo(float).eps
    for k in range(80):
        s.push(t[k], err[k])
        got = s.entries()
        assert np.all(got >= 0.0), (k, got)
        first = int(np.searchsorted(t, t[k] - window + 1e-9, side="right"))  # window (t - W, t]
        exact = np.array([[math.fsum(contrib[first : k + 1, v, a]) for a in range(2)] for v in range(2)])
        # a re-sum happens at least once per window's worth of removals: look back 3 windows
        recent = contrib[int(np.searchsorted(t, t[k] - 3 * window, side="right")) : k + 1]
        tol = 4 * len(recent) * (eps * recent.sum(axis=0) + np.finfo(float).smallest_subnormal)
        assert np.all(np.abs(got - exact) <= tol), (k, got, exact, tol)
    z = SlidingAce(window, 2, mode)  # type: ignore[arg-type]
    for k in range(80):
        z.push(t[k], np.zeros((2, 2)))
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
    with pytest.raises(ValueError, match="first_dt_s"):
        SlidingAce(1.0, 1, first_dt_s=-0.01)
    with pytest.raises(DimensionError, match="finite"):
        s.push(2000.0, np.array([[np.nan, 0.0]]))
    s.reset()
    assert s.value() == 0.0 and len(s) == 0


def test_sliding_no_drift_after_many_pushes() -> None:
    """1e3 m errors for 100 s, then 1e-3 m: once the large ones have left, the entries are the small
    window sums to round-off (a drift of the running sum, positive or negative, would be ~1e-6 here,
    as large as the sums themselves)."""
    s = SlidingAce(0.5, 2, "integral", first_dt_s=0.01)
    rng = np.random.default_rng(6)
    errs = rng.normal(size=(20000, 2, 2)) * np.where(np.arange(20000) < 10000, 1e3, 1e-3)[:, None, None]
    for k in range(20000):
        s.push(k * 0.01, errs[k])
        if k > 10100:
            exact = (errs[k - 49 : k + 1] ** 2).sum(axis=0) * 0.01
            got = s.entries()
            assert np.all(np.abs(got - exact) <= 1e-9 * exact) and np.all(got >= 0.0), (k, got, exact)
    assert len(s) == 50
