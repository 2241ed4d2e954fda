"""How long a link may stay silent before it is lost: a per-link model of its inter-arrival gaps (pure).

A telemetry link delivers datagrams on a period ``T`` (50 Hz here), each lost with some probability and
delayed by some jitter. A silence of ``k`` periods needs ``k`` losses in a row, so the tail of the gap
distribution is *geometric*, ``P(G > t) ~ q^(t / T)``; a Gaussian fit (the original phi-accrual) puts
that tail far too low at 20 % loss, an exponential fit with the gaps' mean (Cassandra's) far too high on
a clean link (0.37 s for 1e-9 at 50 Hz). :class:`GapModel` fits the geometric tail to a window of the
link's own recent gaps and returns the silence whose probability on a live link is ``10**-phi``:

* ``T``: the gaps' 75th percentile (with 20 % loss, 80 % of the gaps are one period; the live link
  brings a vehicle's 50 Hz streams as about 100 unevenly spaced datagrams a second, and a median on
  the short sub-gap would count every long one as a lost period);
* ``q``: the per-period probability that the silence goes on, the geometric MLE over the window with
  each gap counted as ``K = max(1, round(g / T))`` periods (``q = sum(K - 1) / sum(K)``), raised by two
  standard errors and a pseudo-count (a clean window still has an uncertain tail), or the last
  ``recent`` gaps' estimate when that is larger (a link that turns lossy shows it there first). Jitter
  that stretches a gap past ``1.5 T`` counts as a continuation: it raises ``q``, on the safe side;
* the anchor: the window's empirical quantile ``t_m`` with ``m = tail_count`` gaps above it (jitter and
  the first few periods of the tail are measured, not modelled), ``P(G > t_m) = m / n``;
* the timeout: ``t_m + T * ln(10**-phi / (m / n)) / ln(q)``, clamped to ``[floor_s, max_s]``
  (``max_s`` rises to ``slow_link_periods * T`` for a link too slow to be judged within it: a 5 Hz link
  is not lost after one missing datagram). The fit is above ``ceiling_s`` (0.25 s, the old fixed
  timeout) only when the link's own statistics demand it: at 20 % loss with 0-20 ms jitter it asks
  about 0.3 s for phi = 9, on a clean 50 Hz link 0.09 s.

Until ``min_gaps`` gaps were seen the timeout is ``ceiling_s`` (today's fixed rule; for a slow link,
from the fourth gap on, ``slow_link_periods`` periods). Gaps shorter than ``merge_s`` are frames of
one datagram (or a backlog read in one go) and are not gaps. Only arrival
times enter the model: the caller records a gap per arrival, never per tick, so a late tick cannot
stretch a gap. The fit runs every ``refresh`` gaps and at once after a gap past the anchor (a link
that got worse shows it in its tail first), a few microseconds per arrival amortised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GapModel", "GapModelConfig"]


@dataclass(frozen=True)
class GapModelConfig:
    """Parameters of :class:`GapModel` (times in s). ``phi``: minus log10 of the accepted probability that
    one gap of a live link exceeds the timeout (9: at 50 Hz, 1.8e-4 false losses per link-hour if the
    model held exactly). ``ceiling_s``: the limit before the fit; ``max_s``: the hard ceiling."""

    floor_s: float = 0.12
    ceiling_s: float = 0.25
    max_s: float = 0.5
    phi: float = 9.0
    window: int = 512
    min_gaps: int = 256
    tail_count: int = 8
    refresh: int = 32
    merge_s: float = 0.001
    recent: int = 64
    slow_link_periods: float = 5.0

    def __post_init__(self) -> None:
        if not (0.0 < self.floor_s <= self.ceiling_s <= self.max_s and math.isfinite(self.max_s)):
            raise ValueError(f"need 0 < floor_s <= ceiling_s <= max_s (finite), got {self.floor_s}, "
                             f"{self.ceiling_s}, {self.max_s}")
        if not (0.0 < self.phi <= 30.0):
            raise ValueError(f"phi must lie in (0, 30], got {self.phi}")
        if not (16 <= self.min_gaps <= self.window):
            raise ValueError(f"need 16 <= min_gaps <= window, got {self.min_gaps}, {self.window}")
        if not (1 <= self.tail_count < self.min_gaps // 2):
            raise ValueError(f"need 1 <= tail_count < min_gaps / 2, got {self.tail_count}")
        if not (1 <= self.recent <= self.window):
            raise ValueError(f"need 1 <= recent <= window, got {self.recent}")
        if not (self.refresh >= 1 and self.merge_s >= 0.0 and self.slow_link_periods >= 1.0):
            raise ValueError("refresh >= 1, merge_s >= 0 and slow_link_periods >= 1 are required")


@dataclass(frozen=True)
class GapFit:
    """One fit: base period ``period_s``, per-period continuation ``q``, anchor ``t_m`` (s), the timeout."""

    period_s: float
    q: float
    anchor_s: float
    timeout_s: float
    n: int


class GapModel:
    """Rolling window of a link's gaps and the timeout fitted to it (see the module docstring)."""

    __slots__ = ("_buf", "_i", "_n", "_since", "cfg", "fit", "timeout_s")

    def __init__(self, cfg: GapModelConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else GapModelConfig()
        self._buf = np.zeros(self.cfg.window)
        self._i = 0
        self._n = 0
        self._since = 0
        self.fit: GapFit | None = None
        #: the current silence limit, s (ceiling_s until min_gaps gaps were seen)
        self.timeout_s = self.cfg.ceiling_s

    def add(self, gap_s: float) -> None:
        """One inter-arrival gap of a live link (s). Gaps under ``merge_s`` are ignored."""
        cfg = self.cfg
        if gap_s < cfg.merge_s:
            return
        self._buf[self._i] = gap_s
        self._i = (self._i + 1) % cfg.window
        if self._n < cfg.window:
            self._n += 1
        self._since += 1
        fit = self.fit
        if self._n < cfg.min_gaps:  # warm-up: ceiling_s, raised for a link too slow for it
            if self._n >= 4:
                period = float(np.quantile(self._buf[: self._n], 0.75))
                self.timeout_s = max(cfg.ceiling_s, cfg.slow_link_periods * period)
            return
        # refit every `refresh` gaps, and at once on a gap past the tail's anchor (the link got worse)
        if (fit is None or self._since >= cfg.refresh or gap_s > fit.anchor_s):
            self._since = 0
            self.fit = fit_gaps(self._buf[: self._n], cfg, self._recent())
            self.timeout_s = self.fit.timeout_s


    def _recent(self) -> np.ndarray:
        """The last ``recent`` gaps (a link that just got worse shows it there first)."""
        r = min(self.cfg.recent, self._n)
        i = self._i
        if i >= r:
            return self._buf[i - r: i]
        return np.concatenate([self._buf[self._n - (r - i): self._n], self._buf[:i]])


def _continuation(g: np.ndarray, period: float, upper: bool) -> float:
    """The per-period continuation probability q from gaps ``g`` (s): the MLE, or (``upper``) raised by
    a pseudo-count and two standard errors."""
    n = int(g.size)
    extra = float(np.sum(np.maximum(1.0, np.rint(g / period)))) - n  # periods silences went on past the first
    total = extra + n
    if not upper:
        return min(0.999, (extra + 0.5) / (total + 1.0))
    q_hat = (extra + 1.0) / (total + 2.0)
    return min(0.999, q_hat + 2.0 * math.sqrt(q_hat * (1.0 - q_hat) / total))


def fit_gaps(gaps: np.ndarray, cfg: GapModelConfig, recent: np.ndarray | None = None) -> GapFit:
    """The geometric-tail fit of ``gaps`` (s, any order) and its clamped timeout; ``q`` is the larger of
    the whole window's and the ``recent`` gaps' estimate (fast to rise when the link degrades)."""
    g = np.asarray(gaps, dtype=float)
    n = int(g.size)
    period = float(np.quantile(g, 0.75))
    q = _continuation(g, period, upper=True)
    if recent is not None and recent.size:
        q = max(q, _continuation(np.asarray(recent, dtype=float), period, upper=False))
    m = cfg.tail_count
    anchor = float(np.partition(g, n - 1 - m)[n - 1 - m])
    log_eps = -cfg.phi * math.log(10.0) - math.log(m / n)  # ln(eps / P(G > anchor)) < 0
    timeout = anchor + period * max(0.0, log_eps / math.log(q))
    hard = max(cfg.max_s, cfg.slow_link_periods * period)
    return GapFit(period, q, anchor, min(hard, max(cfg.floor_s, timeout)), n)
