"""Rate limits of the command plane and the summary of refused commands (pure: time is passed in).

* :class:`TokenBucket`: ``rate_per_s`` tokens a second up to ``burst``; a command takes one.
* :class:`CommandLimiter`: one bucket per role (``operate``: set_topology/isolate/rejoin, ``drill``):
  a flood of one role cannot starve the other, and a flood is refused before it reaches the loop.
* :class:`RefusalSummary`: refused commands counted by verb and reason; :meth:`RefusalSummary.due`
  hands out one summary per ``interval_s`` (one event with counts instead of one event each).
"""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass

from gcs.bus.auth import ROLE_VERBS

__all__ = ["CommandLimiter", "RefusalSummary", "Summary", "TokenBucket", "role_of"]


def role_of(verb: str) -> str:
    return next((r for r, verbs in ROLE_VERBS.items() if verb in verbs), "operate")


class TokenBucket:
    def __init__(self, rate_per_s: float, burst: int) -> None:
        if not rate_per_s > 0 or burst < 1:
            raise ValueError(f"rate_per_s must be > 0 and burst >= 1, got {rate_per_s}, {burst}")
        self.rate_per_s = float(rate_per_s)
        self.burst = int(burst)
        self._tokens = float(burst)
        self._t: float | None = None

    def take(self, now_s: float) -> bool:
        """One token at time ``now_s`` (monotonic, s): True when there was one."""
        if self._t is not None:
            self._tokens = min(self.burst, self._tokens + max(0.0, now_s - self._t) * self.rate_per_s)
        self._t = now_s
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


class CommandLimiter:
    """``limits``: role -> (rate_per_s, burst). Thread-safe (the bus thread and tests call it)."""

    def __init__(self, limits: Mapping[str, tuple[float, int]]) -> None:
        self._buckets = {role: TokenBucket(r, b) for role, (r, b) in limits.items()}
        self._lock = threading.Lock()

    def allow(self, verb: str, now_s: float) -> bool:
        bucket = self._buckets.get(role_of(verb))
        if bucket is None:
            return True
        with self._lock:
            return bucket.take(now_s)


@dataclass(frozen=True)
class Summary:
    """Refused commands over ``[since_s, until_s]``: ``count`` in all, by verb and by reason."""

    since_s: float
    until_s: float
    count: int
    by_verb: dict[str, int]
    by_reason: dict[str, int]

    def text(self) -> str:
        verbs = ", ".join(f"{v} x{n}" for v, n in sorted(self.by_verb.items()))
        top = ", ".join(f"{r!r} x{n}" for r, n in Counter(self.by_reason).most_common(3))
        return (f"{self.count} command(s) refused in {self.until_s - self.since_s:.1f} s ({verbs}); "
                f"reasons: {top}")


class RefusalSummary:
    """Counts refused commands; one :class:`Summary` per ``interval_s`` at most. Thread-safe."""

    MAX_REASONS = 20

    def __init__(self, interval_s: float) -> None:
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0, got {interval_s}")
        self.interval_s = float(interval_s)
        self.total = 0
        self._lock = threading.Lock()
        self._verbs: Counter[str] = Counter()
        self._reasons: Counter[str] = Counter()
        self._since: float | None = None
        self._last_emit: float | None = None

    def add(self, verb: str | None, reason: str, now_s: float) -> None:
        # the reason is kept short and without the values of the command, so a flood of distinct
        # bad payloads does not grow the counter without bound
        short = reason.split(":", 1)[0][:80] if len(self._reasons) >= self.MAX_REASONS else reason[:160]
        with self._lock:
            self.total += 1
            if self._since is None:
                self._since = now_s
            self._verbs[verb or "?"] += 1
            if short in self._reasons or len(self._reasons) < self.MAX_REASONS:
                self._reasons[short] += 1
            else:
                self._reasons["(other reasons)"] += 1

    def due(self, now_s: float, *, flush: bool = False) -> Summary | None:
        """The summary of what was refused since the last one, when ``interval_s`` has passed since
        the last summary (the first refusal is reported at once) or ``flush``; None otherwise."""
        with self._lock:
            if self._since is None:
                return None
            if not flush and self._last_emit is not None and now_s - self._last_emit < self.interval_s:
                return None
            out = Summary(self._since, now_s, sum(self._verbs.values()), dict(self._verbs),
                          dict(self._reasons))
            self._verbs.clear()
            self._reasons.clear()
            self._since = None
            self._last_emit = now_s
            return out
