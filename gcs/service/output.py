"""Non-blocking line output for the service's stdout/stderr (status lines, ``say``, log records).

A ``print`` on the event loop blocks the whole tick when nobody reads the pipe (a supervisor that
never drains it fills 64 kB in minutes: one tick was 10.6 s late). :class:`LineOutput` instead puts
each line in a bounded queue (``put_nowait``, never blocks) that a daemon thread writes to the file
descriptor with ``os.write`` (no Python buffer lock, so a writer stuck in a full pipe cannot hold up
the interpreter's exit); a line that finds the queue full is dropped and counted in
:attr:`LineOutput.dropped`. :meth:`LineOutput.close` waits a bounded time for the queue to drain.
:class:`LineOutputHandler` routes :mod:`logging` records through one.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import queue
import threading
import time
from typing import IO

__all__ = ["LineOutput", "LineOutputHandler"]

_STOP = None


class LineOutput:
    """``say(line)``: enqueue ``line`` (a newline is added) for ``stream``; never blocks."""

    def __init__(self, stream: IO[str], *, max_lines: int = 1000, name: str = "output") -> None:
        self.stream = stream
        try:
            self._fd: int | None = stream.fileno()
        except (AttributeError, OSError, io.UnsupportedOperation):
            self._fd = None  # not a real file (a test's capture): the thread writes through the stream
        self._q: queue.Queue[str | None] = queue.Queue(max_lines)
        self.dropped = 0
        self.written = 0
        self.write_errors = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"gcs-{name}", daemon=True)
        self._thread.start()

    def say(self, line: str) -> None:
        if self._closed:
            self.dropped += 1
            return
        try:
            self._q.put_nowait(line)
        except queue.Full:
            self.dropped += 1

    __call__ = say

    def pending(self) -> int:
        return self._q.qsize()

    def close(self, timeout_s: float = 2.0) -> bool:
        """Stop taking lines, wait up to ``timeout_s`` for the queue to be written; True when it was
        (False: the reader is gone or stuck; what is left is counted as dropped)."""
        if self._closed:
            return not self._thread.is_alive()
        self._closed = True
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._q.put(_STOP, timeout=max(0.0, deadline - time.monotonic()))
                break
            except queue.Full:
                if time.monotonic() >= deadline:
                    break
        self._thread.join(max(0.0, deadline - time.monotonic()))
        done = not self._thread.is_alive()
        if not done:
            self.dropped += self._q.qsize()
        return done

    def _run(self) -> None:
        fd = self._fd
        while True:
            try:
                line = self._q.get(timeout=0.2)
            except queue.Empty:
                if self._closed:
                    return  # closed and drained (the stop marker may not have fitted in the queue)
                continue
            if line is _STOP:
                return
            data = (line + "\n").encode("utf-8", "replace")
            try:
                if fd is not None:
                    view = memoryview(data)
                    while view:
                        n = os.write(fd, view)
                        view = view[n:]
                else:
                    self.stream.write(line + "\n")
                    self.stream.flush()
                self.written += 1
            except (OSError, ValueError):  # a closed pipe (EPIPE) or stream: counted, the service goes on
                self.write_errors += 1


class LineOutputHandler(logging.Handler):
    """A logging handler whose records go through a :class:`LineOutput` (never blocks the caller)."""

    def __init__(self, out: LineOutput, level: int = logging.NOTSET) -> None:
        super().__init__(level)
        self.out = out

    def emit(self, record: logging.LogRecord) -> None:
        with contextlib.suppress(Exception):
            self.out.say(self.format(record))
