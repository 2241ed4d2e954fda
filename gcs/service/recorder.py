"""The run record of the live service: per tick the formation errors, positions and slots (bounded).

From it: the ACE entries over a window, exactly as the offline simulator reports them (``gcs.control.ace``:
the squared L2 norm per vehicle and axis, ``integral`` mode, m^2 s), and the time series for plots.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs.control import ace as ace_mod
from gcs.service.formation_loop import TickSnapshot

__all__ = ["RunRecorder"]

F64 = NDArray[np.float64]


class RunRecorder:
    """Keeps the newest ``max_ticks`` ticks (default 2 h at 50 Hz)."""

    def __init__(self, n_vehicles: int, max_ticks: int = 360_000) -> None:
        self.n_vehicles = n_vehicles
        self._t: deque[float] = deque(maxlen=max_ticks)
        self._err: deque[F64] = deque(maxlen=max_ticks)
        self._pos: deque[F64] = deque(maxlen=max_ticks)
        self._slot: deque[F64] = deque(maxlen=max_ticks)

    def __len__(self) -> int:
        return len(self._t)

    def record(self, snap: TickSnapshot) -> None:
        self._t.append(snap.t_s)
        if snap.error_ne_m is not None and snap.pos_ne_m is not None and snap.slot_ne_m is not None:
            # the tick's own arrays (fresh per tick, never written again): no per-vehicle loop
            self._err.append(snap.error_ne_m)
            self._pos.append(snap.pos_ne_m)
            self._slot.append(snap.slot_ne_m)
            return
        self._err.append(np.array([v.error_m for v in snap.vehicles]))
        self._pos.append(np.array([v.pos_ned_m[:2] for v in snap.vehicles]))
        self._slot.append(np.array([v.slot_ne_m for v in snap.vehicles]))

    def arrays(self) -> dict[str, F64]:
        """``t`` (T,), ``error``/``pos``/``slot`` (T, V, 2)."""
        if not self._t:
            empty = np.zeros((0, self.n_vehicles, 2))
            return {"t": np.zeros(0), "error": empty, "pos": empty, "slot": empty}
        return {"t": np.asarray(self._t), "error": np.stack(self._err), "pos": np.stack(self._pos),
                "slot": np.stack(self._slot)}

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
