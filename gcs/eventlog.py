"""Append-only JSONL log of events: one JSON object per line, flushed per event.

The bus writes every :class:`protocol.messages.EventMsg` here before it publishes it, so no decision
is lost while Zenoh is down. The file is opened in append mode (a restarted service continues the
same log) and closed in ``finally`` blocks; use it as a context manager or call :meth:`close`.
A write is one ``write`` + ``flush`` (no fsync): it survives the process, not a power cut.
A write that fails (ENOSPC, EIO) raises to the caller (the bus counts it) and calls :attr:`on_error`
once; :meth:`close` never raises for a storage error (it counts it in :attr:`errors`), so a full
disk cannot turn a clean shutdown into a traceback.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import IO

from protocol.messages import EventMsg, PayloadError


class EventLog:
    """``EventLog(path)``: append events to ``path`` (parent directories are created)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._file: IO[str] | None = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self.written = 0
        self.errors = 0  # failed writes (and a failed final flush at close)
        #: called once, with the first storage error (the service raises one ``storage_error`` event)
        self.on_error: Callable[[BaseException], object] | None = None

    def write(self, event: EventMsg) -> None:
        """Append one event as a line and flush. OSError/ValueError if the file is closed or full."""
        line = event.to_json().decode("utf-8")
        with self._lock:
            if self._file is None:
                raise ValueError(f"event log {self.path} is closed")
            try:
                self._file.write(line + "\n")
                self._file.flush()
            except OSError as exc:
                self.errors += 1
                err: OSError = exc
            else:
                self.written += 1
                return
        cb = self.on_error
        if cb is not None:
            self.on_error = None
            cb(err)  # outside the lock: the callback may publish an event that comes back here
        raise err

    def close(self) -> None:
        """Close the file; idempotent."""
        with self._lock:
            f, self._file = self._file, None
        if f is not None:
            try:
                f.close()
            except OSError:  # the final flush hit a full disk: the lines are lost, counted
                self.errors += 1

    @property
    def closed(self) -> bool:
        return self._file is None

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def read_events(path: str | Path) -> list[EventMsg]:
    """Every event of a log, in order; ValueError naming the line for a line that is not an event.

    A torn last line (the process died mid-write) is skipped."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    out: list[EventMsg] = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            out.append(EventMsg.from_json(line))
        except PayloadError as exc:
            if i == len(lines) and not _is_json(line):
                break
            raise ValueError(f"{path}:{i}: {exc}") from None
    return out


def _is_json(line: str) -> bool:
    try:
        json.loads(line)
    except ValueError:
        return False
    return True


__all__ = ["EventLog", "read_events"]
