"""The live tick's timing figures: lateness (start after the deadline) and compute+send time."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["TickStats"]


@dataclass
class TickStats:
    """Tick timing: lateness (start after the deadline) and compute+send time, both in s."""

    ticks: int = 0
    late: int = 0
    skipped: int = 0
    lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=30_000))
    compute_s: deque[float] = field(default_factory=lambda: deque(maxlen=30_000))

    def percentiles_ms(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, data in (("lateness", self.lateness_s), ("compute", self.compute_s)):
            if data:
                arr = np.asarray(data) * 1e3
                out[f"{name}_p50_ms"] = float(np.percentile(arr, 50))
                out[f"{name}_p99_ms"] = float(np.percentile(arr, 99))
                out[f"{name}_max_ms"] = float(arr.max())
        return out
