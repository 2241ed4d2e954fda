"""The run record of the live service: per tick the formation errors, positions and slots (a bounded ring).

From it: the ACE entries over a window, exactly as the offline simulator reports them (``gcs.control.ace``:
the squared L2 norm per vehicle and axis, ``integral`` mode, m^2 s), and the time series for plots.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control import ace as ace_mod
from gcs.service.formation_loop import TickSnapshot

__all__ = ["RunRecorder"]

F64 = NDArray[np.float64]


class RunRecorder:
    """Keeps the newest ticks in a ring of preallocated arrays: at most ``max_ticks`` (default 2 h at
    50 Hz) and at most ``max_bytes`` of arrays (default 64 MB: 86 min of 5 vehicles, 4.4 min of 100),
    whichever is fewer; then the oldest tick is overwritten. Memory is bounded by the budget whatever
    the run's length, the fleet's size or the traffic. The arrays are allocated zeroed (``calloc``):
    the pages become resident as ticks are written, 248 B per tick of 5 vehicles, smoothly up to the
    budget (no copy, no step)."""

    def __init__(self, n_vehicles: int, max_ticks: int = 360_000, max_bytes: int = 64 << 20) -> None:
        self.n_vehicles = n_vehicles
        per_tick = 8 * (1 + 3 * 2 * max(1, n_vehicles))
        self.capacity = cap = max(2, min(max_ticks, max_bytes // per_tick))
        V = n_vehicles
        self._n = 0  # ticks recorded in total
        self._t = np.zeros(cap)
        self._err, self._pos, self._slot = np.zeros((cap, V, 2)), np.zeros((cap, V, 2)), np.zeros((cap, V, 2))

    def __len__(self) -> int:
        return min(self._n, self.capacity)

    def record(self, snap: TickSnapshot) -> None:
        i = self._n % self.capacity
        self._t[i] = snap.t_s
        if snap.error_ne_m is not None and snap.pos_ne_m is not None and snap.slot_ne_m is not None:
            self._err[i] = snap.error_ne_m
            self._pos[i] = snap.pos_ne_m
            self._slot[i] = snap.slot_ne_m
        else:
            self._err[i] = [v.error_m for v in snap.vehicles]
            self._pos[i] = [v.pos_ned_m[:2] for v in snap.vehicles]
            self._slot[i] = [v.slot_ne_m for v in snap.vehicles]
        self._n += 1

    def _ordered(self) -> tuple[F64, F64, F64, F64]:
        cap = self._t.size
        n = min(self._n, cap)
        if self._n <= cap:
            idx = np.arange(n)
        else:
            start = self._n % cap
            idx = np.concatenate([np.arange(start, cap), np.arange(0, start)])
        return self._t[idx], self._err[idx], self._pos[idx], self._slot[idx]

    @property
    def nbytes(self) -> int:
        return int(self._t.nbytes + self._err.nbytes + self._pos.nbytes + self._slot.nbytes)

    def arrays(self) -> dict[str, F64]:
        """``t`` (T,), ``error``/``pos``/``slot`` (T, V, 2), oldest first."""
        t, e, p, sl = self._ordered()
        return {"t": t, "error": e, "pos": p, "slot": sl}

    def ace(self, sysids: Sequence[int], window_s: tuple[float, float] | None = None) -> dict[str, Any]:
        """ACE and its entries over ``window_s`` (default: the whole record), named as Table 3's columns
        (``L_x``, ``L_z``, ``F1_x`` ...) and by sysid."""
        a = self.arrays()
        t = a["t"]
        if t.size < 2:
            raise ValueError("fewer than two ticks recorded")
        window = (float(t[0]), float(t[-1]) + 1e-9) if window_s is None else window_s
        e = ace_mod.l2_entries(t, a["error"], window, "integral")
        names = ["L"] + [f"F{i}" for i in range(1, len(sysids))]
        entries = {}
        for i, nm in enumerate(names):
            entries[f"{nm}_x"] = float(e[i, 0])
            entries[f"{nm}_z"] = float(e[i, 1])
        return {"ace": float(ace_mod.ace_value(e)), "entries": entries, "window_s": list(window),
                "sysids": list(sysids)}
