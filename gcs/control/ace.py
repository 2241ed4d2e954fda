"""Accumulated cooperative error (ACE), eq. (39) of the paper (pure numpy).

Per UAV and per axis (x, z) the squared L2 norm of the formation error over a window:

* ``mode="integral"`` (default): ``sum_k e_k^2 dt_k``, a Riemann sum of ``int e^2 dt`` in m^2 s;
  independent of the sample rate, so offline (100 Hz) and live (50 Hz) figures compare;
* ``mode="sum"``: ``sum_k e_k^2`` in m^2, eq. (39) read literally (scales with the sample rate).

The window is half-open, ``t0 <= t_k < t1``; ``dt_k = t_{k+1} - t_k`` (a sample holds until the
next one), the last sample of a series reusing the previous interval.
ACE is the mean of the ``2 N`` x/z entries of all N vehicles, leader included: Table 3's ACE
column is the mean of its ten entries (e.g. FRFTC 2&5: mean(0, 0, 4.49, .14, 4.57, .14, 4.63,
.14, 4.66, .14) = 1.9 ~ the printed 1.89).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs.control.checks import check_matrix

F64 = NDArray[np.float64]
L2Mode = Literal["integral", "sum"]
MODES: tuple[str, ...] = ("integral", "sum")
_TIME_TOL = 1e-9


def _check_mode(mode: str) -> None:
    if mode not in MODES:
        raise ValueError(f"l2 mode must be one of {MODES}, got {mode!r}")


def sample_weights(t: ArrayLike, mode: L2Mode = "integral") -> F64:
    """Weight of each sample: its hold interval (integral) or 1 (sum)."""
    _check_mode(mode)
    t_ = np.asarray(t, dtype=float)
    if mode == "sum":
        return np.ones_like(t_)
    if t_.size < 2:
        return np.zeros_like(t_)
    d = np.diff(t_)
    if np.any(d <= 0):
        raise ValueError("sample times must be strictly increasing")
    return np.append(d, d[-1])


def l2_entries(
    t: ArrayLike, err: ArrayLike, window: tuple[float, float] = (20.0, 40.0), mode: L2Mode = "integral"
) -> F64:
    """Squared L2 norms over the window: ``err[T, ..., N, 2]`` sampled at ``t[T]`` -> ``[..., N, 2]``."""
    t_ = np.asarray(t, dtype=float)
    e = np.asarray(err, dtype=float)
    if e.shape[0] != t_.shape[0]:
        raise ValueError(f"err has {e.shape[0]} samples but t has {t_.shape[0]}")
    t0, t1 = window
    if not t1 > t0:
        raise ValueError(f"window must have t1 > t0, got {window}")
    w = sample_weights(t_, mode)
    mask = (t_ >= t0 - _TIME_TOL) & (t_ < t1 - _TIME_TOL)
    wm = np.where(mask, w, 0.0)
    return np.asarray(np.tensordot(wm, e * e, axes=(0, 0)))


def ace_value(entries: ArrayLike) -> F64:
    """ACE: mean over the last two axes (vehicles x {x, z}) of the entries."""
    return np.asarray(np.mean(np.asarray(entries, dtype=float), axis=(-2, -1)))


class SlidingAce:
    """ACE over a sliding time window, for the live loop.

    ``push(t_s, err[N, 2])`` adds one sample (the window ending at ``t_s``), ``value()`` is the ACE,
    ``entries()`` the per-vehicle squared norms. Each push is O(1) in the number of samples
    (amortized: old samples leave from the left, a periodic exact re-sum removes round-off).
    Memory is bounded by ``max_samples``; when more samples fall in the window the oldest are
    dropped (the window then covers the newest ``max_samples`` samples).

    Why the running sums never go negative (no clamp hides a drift): a push adds a non-negative
    contribution ``w e^2``, and a floating-point sum of non-negative numbers is non-negative; only
    the removal of an old sample can leave a negative (round-off) entry, and right after the
    removals a negative entry triggers the exact re-sum of the buffer, itself a sum of non-negative
    numbers. Between re-sums (at most ``len(buffer)`` removals apart) an entry differs from the
    exact window sum by round-off only: about ``eps`` times the number of additions and removals
    since the last re-sum times the largest running sum in that time.

    In ``integral`` mode a sample's weight is its interval to the previous sample (backward
    rectangle: causal, so ``value()`` is final at each push); the first sample weighs
    ``first_dt_s`` (default 0). On a uniform grid it matches :func:`l2_entries` over the same
    window up to the samples on the window's edges.
    """

    def __init__(
        self,
        window_s: float,
        n_vehicles: int,
        mode: L2Mode = "integral",
        max_samples: int = 100_000,
        first_dt_s: float = 0.0,
    ) -> None:
        _check_mode(mode)
        if not (window_s > 0 and math.isfinite(window_s)):
            raise ValueError(f"window_s must be > 0, got {window_s}")
        if n_vehicles < 1:
            raise ValueError(f"n_vehicles must be >= 1, got {n_vehicles}")
        if max_samples < 1:
            raise ValueError(f"max_samples must be >= 1, got {max_samples}")
        if not (first_dt_s >= 0.0 and math.isfinite(first_dt_s)):
            raise ValueError(f"first_dt_s must be >= 0 and finite, got {first_dt_s}")
        self.window_s = float(window_s)
        self.n_vehicles = int(n_vehicles)
        self.mode: L2Mode = mode
        self.max_samples = int(max_samples)
        self.first_dt_s = float(first_dt_s)
        self._buf: deque[tuple[float, F64]] = deque()
        self._sum = np.zeros((self.n_vehicles, 2))
        self._t_last: float | None = None
        self._pops = 0

    def __len__(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()
        self._sum[:] = 0.0
        self._t_last = None
        self._pops = 0

    def push(self, t_s: float, err: ArrayLike) -> None:
        e = check_matrix("err", err, (self.n_vehicles, 2))
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s}")
        if self._t_last is not None and t_s <= self._t_last:
            raise ValueError(f"sample times must increase: {t_s} after {self._t_last}")
        w = 1.0 if self.mode == "sum" else self.first_dt_s if self._t_last is None else t_s - self._t_last
        contrib = w * e * e
        self._buf.append((float(t_s), contrib))
        self._sum += contrib
        self._t_last = float(t_s)
        # the window (t_s - W, t_s]
        while self._buf and (
            self._buf[0][0] <= t_s - self.window_s + _TIME_TOL or len(self._buf) > self.max_samples
        ):
            _, old = self._buf.popleft()
            self._sum -= old
            self._pops += 1
        if self._pops >= max(len(self._buf), 1) or bool(np.any(self._sum < 0.0)):
            self._resum()

    def _resum(self) -> None:
        self._sum = np.zeros((self.n_vehicles, 2))
        for _, c in self._buf:
            self._sum += c
        self._pops = 0

    def entries(self) -> F64:
        """Per-vehicle squared norms ``(N, 2)`` over the window (a copy; never negative)."""
        return self._sum.copy()

    def value(self) -> float:
        return float(np.mean(self.entries()))
