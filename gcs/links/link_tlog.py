"""The fleet link's tlog: every valid frame received and every frame sent, with its wall time
(MAVProxy's format, read by ``mavlogdump.py``). A storage error (ENOSPC, EIO) stops the tlog, is
counted and raises one ``storage_error`` event; the link flies on."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path

from gcs.links.link_counters import LinkCounters
from protocol.link import TlogWriter

__all__ = ["LinkTlog"]


class LinkTlog:
    """Owned by the link; ``writer`` is None when there is no tlog or it stopped."""

    def __init__(self, path: Path | None, wall_clock: Callable[[], float], counters: LinkCounters,
                 report: Callable[..., None]) -> None:
        self.path = path
        self.wall_clock = wall_clock
        self.counters = counters
        self.report = report  # the link's event sink: (kind, reason, sysid, **detail)
        self.writer: TlogWriter | None = None

    def open(self) -> None:
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = TlogWriter(self.path)

    def write(self, frame: bytes) -> None:
        tl = self.writer
        if tl is None:
            return
        try:
            tl.write(frame, self.wall_clock())
        except (OSError, ValueError) as exc:
            self.writer = None
            with contextlib.suppress(Exception):
                tl.close()
            self._failed(exc)

    def close(self) -> None:
        """Close it (complete: flushed). Idempotent."""
        if self.writer is not None:
            tl, self.writer = self.writer, None
            try:
                tl.close()
            except (OSError, ValueError) as exc:  # the last flush hit a full disk: counted, not raised
                self._failed(exc)

    def _failed(self, exc: BaseException) -> None:
        self.counters.tlog_errors += 1
        if self.counters.tlog_errors == 1:
            why = getattr(exc, "strerror", None) or str(exc)
            self.report("storage_error", f"tlog {self.path}: {why}; the tlog stopped, the formation "
                        "flies on", None, what="tlog", path=str(self.path))
