"""The fixed-rate step clock of the vehicles' physics loop and the ground station's control tick.

Deadlines lie on a grid (``t0 + k * period``): the loop sleeps until the next deadline and never
``sleep(period)`` after the work, which would drift by the work's duration every step. Late steps
are counted; a loop that fell far behind skips ahead (counted) instead of bursting to catch up.
Pure: the clock is injected (monotonic seconds); the caller does the sleeping.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

__all__ = ["DeadlineScheduler"]


class DeadlineScheduler:
    """Fixed-rate step clock: step k (k = 1, 2, ...) is due at ``t0 + k * period`` and advances the
    simulation to ``k * period``.

    After each step :meth:`step_done` counts the step late when the next deadline has already
    passed; if the loop falls more than ``max_lag_s`` behind it skips ahead (counted) instead of
    bursting. ``clock`` is injected (monotonic seconds).
    """

    def __init__(self, period_s: float, clock: Callable[[], float] = time.monotonic,
                 max_lag_s: float = 0.25) -> None:
        if not (period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = period_s
        self.clock = clock
        self.max_lag_s = max_lag_s
        self.t0 = clock()
        self.k = 1
        self.steps = 0
        self.late = 0
        self.skipped = 0
        self.max_lag = 0.0

    def restart(self) -> None:
        """Start the grid now (before any step): set-up time is not counted against step 1."""
        if self.steps == 0:
            self.t0 = self.clock()

    @property
    def sim_time_s(self) -> float:
        """Time of the step that is due next, relative to the start."""
        return self.k * self.period_s

    @property
    def next_deadline(self) -> float:
        return self.t0 + self.k * self.period_s

    def delay(self) -> float:
        return self.next_deadline - self.clock()

    def step_done(self) -> None:
        self.steps += 1
        self.k += 1
        lag = self.clock() - self.next_deadline
        if lag > 0.0:
            self.late += 1
            self.max_lag = max(self.max_lag, lag)
            if lag > self.max_lag_s:
                skip = int(lag // self.period_s)
                self.k += skip
                self.skipped += skip
