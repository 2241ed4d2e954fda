"""Scheduled fault injection from the fleet file: ``[[faults]]`` entries as timed parameter sets."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

from vehicle_sim.config import FaultInjection
from vehicle_sim.model.params import ParamStore

__all__ = ["FaultSchedule"]


@dataclass
class _FaultEvent:
    t_s: float
    sysid: int
    param: str
    value: float | None  # None: restore the value saved by the paired injection
    pair: int


class FaultSchedule:
    """Scheduled parameter sets from the fleet file (``[[faults]]``), with optional restore.

    :meth:`due` pops the sets due at a fleet time; the fleet applies each one and, for an
    injection, hands the value it replaced to :meth:`remember`, which the paired restore puts back.
    A ``sysid`` of 0 means every vehicle. Pure (the fleet's physics loop passes its time).
    """

    def __init__(self, faults: Iterable[FaultInjection], sysids: Iterable[int]) -> None:
        self._sysids = list(sysids)
        events: list[_FaultEvent] = []
        for i, f in enumerate(faults):
            name = ParamStore().spec(f.param).name
            events.append(_FaultEvent(float(f.at_s), int(f.sysid), name, float(f.value), i))
            if f.restore_at_s is not None:
                events.append(_FaultEvent(float(f.restore_at_s), int(f.sysid), name, None, i))
        events.sort(key=lambda e: (e.t_s, e.value is not None))
        self._events = deque(events)
        self._saved: dict[tuple[int, int], float] = {}

    def __len__(self) -> int:
        return len(self._events)

    def due(self, t_s: float) -> list[tuple[int, str, float, str]]:
        """Pop the events due at ``t_s``: (sysid, param, value, label); the label is ``inject#N``
        (N pairs it with its restore) or ``restore`` (value = the one saved by :meth:`remember`)."""
        out: list[tuple[int, str, float, str]] = []
        while self._events and self._events[0].t_s <= t_s + 1e-9:
            ev = self._events.popleft()
            targets = self._sysids if ev.sysid == 0 else [ev.sysid]
            for sid in targets:
                if ev.value is None:
                    if (ev.pair, sid) in self._saved:
                        out.append((sid, ev.param, self._saved.pop((ev.pair, sid)), "restore"))
                else:
                    out.append((sid, ev.param, ev.value, f"inject#{ev.pair}"))
        return out

    def remember(self, pair_label: str, sysid: int, previous: float) -> None:
        """The value ``sysid``'s parameter had before the injection ``pair_label`` (for its restore)."""
        if pair_label.startswith("inject#"):
            self._saved[(int(pair_label[7:]), sysid)] = previous
