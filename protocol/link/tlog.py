"""A telemetry log tap in MAVProxy's ``.tlog`` format, readable by ``mavlogdump.py`` and pymavlink.

Format: a sequence of records, each an 8-byte big-endian timestamp (microseconds since the Unix
epoch) followed by the raw bytes of ONE MAVLink frame. One frame per record is required:
pymavlink's reader (``mavutil.mavlogfile``) reads a timestamp, then exactly the bytes of one frame
(its length comes from the frame header), then the next timestamp -- a second frame in the same
record would be read as a timestamp. :meth:`TlogWriter.write_datagram` therefore splits a
datagram into its frames (:func:`protocol.link.frames.split_frames`), all with the same time.

Both directions go into one file (MAVProxy logs its sent and received frames alike); the frames'
source sysid tells them apart. Writes are buffered: :meth:`TlogWriter.flush` pushes them to the OS
(a service flushes every second or so), :meth:`TlogWriter.close` flushes and closes. Time is
injected (``unix_time_s`` per write).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from protocol.link.frames import split_frames

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends timestamped frames to a ``.tlog`` file (created or truncated; ``append=True`` keeps it)."""

    def __init__(self, path: str | os.PathLike[str], *, append: bool = False) -> None:
        self.path = Path(path)
        self._f: BinaryIO | None = self.path.open("ab" if append else "wb")
        #: Records (frames) written so far.
        self.records = 0

    @property
    def closed(self) -> bool:
        return self._f is None

    def write(self, frame_bytes: bytes, unix_time_s: float) -> None:
        """One record: the timestamp, then ``frame_bytes`` (exactly one MAVLink frame)."""
        f = self._f
        if f is None:
            raise ValueError(f"tlog {self.path} is closed")
        usec = int(unix_time_s * 1e6)
        if usec < 0:
            raise ValueError(f"unix_time_s must be >= 0, got {unix_time_s}")
        f.write(_STAMP.pack(usec) + bytes(frame_bytes))
        self.records += 1

    def write_datagram(self, data: bytes, unix_time_s: float) -> int:
        """Every frame of a datagram, one record each (same time); returns how many were written."""
        frames = split_frames(data)
        for frame in frames:
            self.write(frame, unix_time_s)
        return len(frames)

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        f, self._f = self._f, None
        if f is not None:
            f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
