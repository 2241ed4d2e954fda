"""Datagram parsing and frame checks: one UDP datagram in, its well-formed MAVLink 2 messages out.

MAVLink over UDP puts whole frames in a datagram (ArduPilot, MAVProxy and mavlink-router never split
a frame across datagrams), so the parser is reset after each datagram and a frame cut short by the
end of the datagram is counted as truncated, never completed by the next datagram (which would let a
sender splice frames from two datagrams, or one lost datagram corrupt the next).

Rejections, each counted in :class:`FrameCounters`:

* ``rx_bad_crc``: a frame whose CRC does not match (pymavlink's ``BAD_DATA`` with a CRC reason);
* ``rx_bad_data``: garbage runs, bad lengths, undecodable frames (other ``BAD_DATA``, or an
  exception pymavlink raised on hostile input);
* ``rx_truncated``: bytes of an incomplete frame left at the end of the datagram;
* ``rx_unknown_msgid``: a frame with a message id the dialect does not know;
* ``rx_mavlink1``: a MAVLink 1 frame (this project speaks MAVLink 2 only). A *valid* MAVLink 1
  frame is reported by :attr:`DatagramParser.saw_mavlink1`: its sender is a real MAVLink 1 speaker,
  which the vehicles remember so that it receives their MAVLink 2 stream and can switch (as mavutil
  does).

Signatures are not checked here: a signed frame is well-formed whatever its key
(:mod:`protocol.link.signing` decides about it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from protocol.mavlink import MAVLINK2_STX, mavlink2

__all__ = ["DatagramParser", "FrameCounters", "FrameCountersSnapshot", "split_frames"]

_HEADER_LEN_V1 = mavlink2.HEADER_LEN_V1
_STX_V1 = mavlink2.PROTOCOL_MARKER_V1


@dataclass
class FrameCounters:
    """Receive counters of one link (all monotonic). :meth:`snapshot` gives a frozen copy."""

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0
    rx_invalid_datagrams: int = 0  # datagrams that carried no valid MAVLink 2 message
    rx_bad_data: int = 0  # garbage runs, bad lengths, undecodable frames
    rx_bad_crc: int = 0
    rx_truncated: int = 0  # a frame cut short by the end of the datagram
    rx_mavlink1: int = 0
    rx_unknown_msgid: int = 0

    def snapshot(self) -> FrameCountersSnapshot:
        """The counters now, frozen (only the fields of :class:`FrameCounters`, also in subclasses)."""
        return FrameCountersSnapshot(**{f.name: getattr(self, f.name)
                                        for f in dataclasses.fields(FrameCountersSnapshot)})


@dataclass(frozen=True)
class FrameCountersSnapshot:
    """An immutable copy of :class:`FrameCounters` (e.g. for a per-tick status snapshot); the same
    fields (a dataclass cannot be frozen in a subclass only; a test keeps the two in step)."""

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0
    rx_invalid_datagrams: int = 0
    rx_bad_data: int = 0
    rx_bad_crc: int = 0
    rx_truncated: int = 0
    rx_mavlink1: int = 0
    rx_unknown_msgid: int = 0


class DatagramParser:
    """Parses whole UDP datagrams with one pymavlink codec (``protocol.mavlink.make_codec``; it must
    hold no signing key: signatures are checked separately) and counts into ``counters``.

    :meth:`parse` counts ``rx_datagrams``, ``rx_bytes`` and every rejection. With
    ``count_accepted=True`` (the default) it also counts each returned message in ``rx_messages``
    and a datagram without any in ``rx_invalid_datagrams``; a caller that accepts or rejects
    messages after parsing (signing, routing: the vehicles) passes False and counts those itself.
    """

    __slots__ = ("codec", "count_accepted", "counters", "saw_mavlink1")

    def __init__(self, codec: mavlink2.MAVLink, counters: FrameCounters | None = None, *,
                 count_accepted: bool = True) -> None:
        self.codec = codec
        self.counters = counters if counters is not None else FrameCounters()
        self.count_accepted = count_accepted
        #: The last parsed datagram held at least one valid (CRC-checked) MAVLink 1 frame.
        self.saw_mavlink1 = False

    def parse(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """The well-formed MAVLink 2 messages of one datagram, in order."""
        st = self.counters
        st.rx_datagrams += 1
        st.rx_bytes += len(data)
        try:
            msgs = self.codec.parse_buffer(data) or []
        except Exception:  # pymavlink raises more than MAVError on hostile input
            msgs = []
            st.rx_bad_data += 1
        self._reset()
        good: list[mavlink2.MAVLink_message] = []
        v1 = False
        for msg in msgs:
            if self._check_frame(msg):
                good.append(msg)
            elif not v1 and _is_valid_v1(msg):
                v1 = True
        self.saw_mavlink1 = v1
        if self.count_accepted:
            st.rx_messages += len(good)
            if not good:
                st.rx_invalid_datagrams += 1
        return good

    def _reset(self) -> None:
        """Forget a partial frame at the end of the datagram (counted as truncated)."""
        rx = self.codec
        if rx.buf_len() > 0:
            self.counters.rx_truncated += 1
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = _HEADER_LEN_V1 + 2
        rx.have_prefix_error = False

    def _check_frame(self, msg: mavlink2.MAVLink_message) -> bool:
        st = self.counters
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if "CRC" in str(getattr(msg, "reason", "")):
                st.rx_bad_crc += 1
            else:
                st.rx_bad_data += 1
            return False
        if mtype == "UNKNOWN" or isinstance(msg, mavlink2.MAVLink_unknown):
            st.rx_unknown_msgid += 1
            return False
        buf = msg.get_msgbuf()
        if not buf or buf[0] != MAVLINK2_STX:
            st.rx_mavlink1 += 1
            return False
        return True


def _is_valid_v1(msg: mavlink2.MAVLink_message) -> bool:
    if msg.get_type() in ("BAD_DATA", "UNKNOWN"):
        return False
    buf = msg.get_msgbuf()
    return bool(buf) and buf[0] == _STX_V1


def split_frames(data: bytes) -> list[bytes]:
    """The frames of a datagram by their headers alone (MAVLink 2 and 1; no CRC check): bytes before
    a start marker are skipped, an incomplete last frame is dropped. For recording raw traffic
    (:class:`protocol.link.tlog.TlogWriter`); to *accept* frames use :class:`DatagramParser`."""
    out: list[bytes] = []
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == MAVLINK2_STX:
            if i + 3 > n:
                break
            length = 12 + data[i + 1] + (13 if data[i + 2] & mavlink2.MAVLINK_IFLAG_SIGNED else 0)
        elif stx == _STX_V1:
            if i + 2 > n:
                break
            length = 8 + data[i + 1]
        else:
            i += 1
            continue
        if i + length > n:
            break
        out.append(bytes(data[i:i + length]))
        i += length
    return out
