"""Rate limit of repeated events per key (pure; time injected, s): the first occurrence is reported
at once, later ones at most once per ``period_s`` with the number suppressed in between, so a flood
of duplicates or tool commands costs one event a period, not one each."""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass, field

__all__ = ["Throttle"]


@dataclass
class Throttle:
    period_s: float = 10.0
    max_keys: int = 256  # keys beyond this are folded into one (a flood from many ports)
    _next: dict[Hashable, float] = field(default_factory=dict)
    _held: dict[Hashable, int] = field(default_factory=dict)

    def hit(self, key: Hashable, t_s: float) -> int | None:
        """Count one occurrence of ``key`` at ``t_s``; the number of occurrences to report now
        (this one and those held back since the last report), or None to stay quiet."""
        if key not in self._next and len(self._next) >= self.max_keys:
            key = "_other"
        held = self._held.get(key, 0) + 1
        if t_s < self._next.get(key, float("-inf")):
            self._held[key] = held
            return None
        self._held[key] = 0
        self._next[key] = t_s + self.period_s
        return held
