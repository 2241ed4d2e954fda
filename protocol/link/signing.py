"""MAVLink 2 signing for both sides (vehicles and ground station): key files and the inbound policy.

Outgoing frames are signed by the codec (:func:`protocol.mavlink.make_codec` with the key;
:meth:`protocol.link.encoder.Encoder.refresh_timestamp` keeps its timestamp at the wall clock).

Key file formats accepted by :func:`load_key_file` (checked in this order):

1. exactly 32 bytes: the raw secret key (binary);
2. 64 hexadecimal characters (surrounding whitespace ignored): the key in hex;
3. anything else: a passphrase (UTF-8, surrounding whitespace and the trailing newline stripped),
   hashed with SHA-256 -- the same derivation as MAVProxy's ``signing setup PASSPHRASE``, so a
   fleet started with ``--signing-key pass.txt`` talks to a MAVProxy that ran
   ``signing setup <the same passphrase>``. A passphrase of exactly 32 characters without a
   newline would be read as a raw key: end the file with a newline to make it a passphrase.

An all-zero key is refused (MAVLink uses it to mean "signing off").

Inbound policy (:class:`SigningPolicy`): with a key configured, an endpoint signs every frame it
sends and verifies every signed frame it receives *itself* (the pymavlink parser used for input
holds no key). A frame with a wrong signature or a replayed timestamp is dropped whatever its
type. Unsigned frames are dropped if they could change the vehicle's state --
COMMAND_LONG, COMMAND_INT, SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT,
SET_MODE, PARAM_SET, SETUP_SIGNING, MISSION_* writes -- and accepted otherwise (HEARTBEAT,
PARAM_REQUEST_*, REQUEST_DATA_STREAM, TIMESYNC), so an unsigned observer can still watch and
read parameters but cannot fly or reconfigure the aircraft. With ``strict=True`` every unsigned
frame is dropped, as ArduPilot does once signing is on. The vehicle parameter ``SIGNING_REQUIRE``
(set to 1 by the fleet when a key is configured) switches the unsigned-frame rejection at run time;
a wrong signature or a replay is rejected whatever it says.

Replay protection follows the MAVLink signing spec ("Accepting Signed Packets"): the 48-bit
timestamp (10 us units since 2015-01-01 00:00:00 UTC) must grow per (link id, sysid, compid) stream;
a new stream is accepted if it is no more than one minute behind our own clock. Two additions:

* the stream's timestamp is only advanced after the signature verified (unlike pymavlink's built-in
  check), so a forged frame cannot block a genuine stream;
* a timestamp more than :data:`FUTURE_MAX_TICKS` (60 s) *ahead* of our clock is rejected (counted as a
  replay) and does not advance the record: one frame stamped a year ahead -- a key holder's clock
  gone wrong, or a frame signed for later use -- would otherwise lock that stream out until restart.

The last timestamps live in a :class:`ReplayRecord`; each :class:`SigningPolicy` has its own unless
one is passed in. The fleet shares one record between all its vehicles, as ArduPilot shares one
``signing_streams`` table between all its channels: a frame accepted by one vehicle is a replay for
every other. One frame legitimately reaches several endpoints (a GCS sends one signed HEARTBEAT to
every vehicle; the fleet router fans a merged-port broadcast out): the record therefore accepts the
*same* timestamp of a stream again at *another* endpoint when it comes from the same source address
within :data:`COPY_WINDOW_TICKS` (0.1 s) of its first acceptance -- a copy, not a replay. A frame
captured and sent again later, from another address, or to an endpoint that accepted it already, is
a replay.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import stat
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from protocol.mavlink import mavlink2, signing_timestamp

__all__ = [
    "COPY_WINDOW_TICKS",
    "FUTURE_MAX_TICKS",
    "KEY_LEN",
    "NEW_STREAM_MAX_LAG_TICKS",
    "PROTECTED_MSG_IDS",
    "SIGNATURE_BLOCK_LEN",
    "TICKS_PER_S",
    "ReplayRecord",
    "SigningKeyError",
    "SigningPolicy",
    "Stream",
    "Verdict",
    "key_file_is_private",
    "key_from_passphrase",
    "load_key_file",
    "parse_key",
]

KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13  # link_id (1) + timestamp (6) + signature (6)
#: Signing timestamps count 10 microsecond ticks (since 2015-01-01T00:00:00Z).
TICKS_PER_S = 100_000
#: How far a new stream's timestamp may lag behind our clock (MAVLink spec: one minute).
NEW_STREAM_MAX_LAG_TICKS = 60 * TICKS_PER_S
#: How far a timestamp may run ahead of our clock before it is refused (clock skew margin, 60 s).
FUTURE_MAX_TICKS = 60 * TICKS_PER_S
#: The same frame (stream, timestamp) from the same source within this many ticks is a copy (0.1 s).
COPY_WINDOW_TICKS = TICKS_PER_S // 10
#: Copies remembered at most (the oldest forgotten first: under a flood a copy may read as a replay).
COPY_MEMO_MAX = 4096

#: Message ids an unsigned frame may not carry when signing is on.
PROTECTED_MSG_IDS: frozenset[int] = frozenset(
    {
        mavlink2.MAVLINK_MSG_ID_COMMAND_LONG,
        mavlink2.MAVLINK_MSG_ID_COMMAND_INT,
        mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
        mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
        mavlink2.MAVLINK_MSG_ID_SET_MODE,
        mavlink2.MAVLINK_MSG_ID_PARAM_SET,
        mavlink2.MAVLINK_MSG_ID_SETUP_SIGNING,
        mavlink2.MAVLINK_MSG_ID_MISSION_COUNT,
        mavlink2.MAVLINK_MSG_ID_MISSION_ITEM,
        mavlink2.MAVLINK_MSG_ID_MISSION_ITEM_INT,
        mavlink2.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
        mavlink2.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
    }
)


class SigningKeyError(ValueError):
    """A signing key file that cannot be used (missing, empty, all-zero)."""


def key_from_passphrase(passphrase: str) -> bytes:
    """MAVProxy's derivation (``signing setup PASSPHRASE``): SHA-256 of the UTF-8 passphrase."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def parse_key(data: bytes) -> bytes:
    """Turn a key file's content into the 32-byte secret key (formats in the module docstring)."""
    if len(data) == KEY_LEN:
        key = bytes(data)
    else:
        try:
            text = data.decode("utf-8").strip()
        except UnicodeDecodeError as exc:
            raise SigningKeyError(
                f"key file is neither 32 raw bytes ({len(data)} bytes given) nor UTF-8 text"
            ) from exc
        if not text:
            raise SigningKeyError("key file is empty")
        if len(text) == 2 * KEY_LEN and all(c in "0123456789abcdefABCDEF" for c in text):
            key = bytes.fromhex(text)
        else:
            key = key_from_passphrase(text)
    if key == bytes(KEY_LEN):
        raise SigningKeyError("an all-zero key means 'signing off' in MAVLink; refusing it")
    return key


def load_key_file(path: str | os.PathLike[str]) -> bytes:
    """Read and parse a key file; :class:`SigningKeyError` names the path on failure."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"cannot read signing key file {str(p)!r}: {exc.strerror}") from exc
    try:
        return parse_key(data)
    except SigningKeyError as exc:
        raise SigningKeyError(f"signing key file {str(p)!r}: {exc}") from exc


def key_file_is_private(path: str | os.PathLike[str]) -> bool:
    """True when group and others cannot read the key file (a warning-worthy check, not a rule)."""
    try:
        mode = Path(path).stat().st_mode
    except OSError:
        return False
    return not (mode & (stat.S_IRGRP | stat.S_IROTH))


class Verdict(enum.Enum):
    """What :meth:`SigningPolicy.check` decided about one frame."""

    UNSIGNED_ACCEPTED = "unsigned_accepted"
    UNSIGNED_REJECTED = "unsigned_rejected"
    SIGNED_OK = "signed_ok"
    BAD_SIGNATURE = "bad_signature"
    REPLAY = "replay"

    @property
    def accepted(self) -> bool:
        return self in (Verdict.UNSIGNED_ACCEPTED, Verdict.SIGNED_OK)

    def count_rejection(self, counters: object) -> None:
        """Add one to the ``rx_<verdict>`` counter of a rejected frame on ``counters`` (both sides'
        stats objects name them ``rx_unsigned_rejected``, ``rx_bad_signature``, ``rx_replay``)."""
        if not self.accepted:
            name = f"rx_{self.value}"
            setattr(counters, name, getattr(counters, name) + 1)


#: A signing stream: (link id, source sysid, source compid).
Stream = tuple[int, int, int]


class ReplayRecord:
    """The last accepted signing timestamp per stream (link id, sysid, compid).

    :meth:`accept` applies the rules of the module docstring and advances the record; one record may
    be shared by several :class:`SigningPolicy` objects so that a frame accepted by one of them is a
    replay for all (one record per fleet process). Memory: one entry per stream seen with a valid
    signature (the key holders only) plus at most :data:`COPY_MEMO_MAX` recent acceptances.
    """

    __slots__ = ("_copies", "_last", "_order")

    def __init__(self) -> None:
        self._last: dict[Stream, int] = {}
        self._copies: dict[tuple[Stream, int, object], set[object]] = {}  # -> endpoints that accepted it
        self._order: deque[tuple[int, tuple[Stream, int, object]]] = deque()

    def __len__(self) -> int:
        return len(self._last)

    def last(self, stream: Stream) -> int | None:
        """The last accepted timestamp of ``stream`` (10 us ticks), None for a new stream."""
        return self._last.get(stream)

    def accept(self, stream: Stream, timestamp: int, now_ticks: int, source: object = None,
               endpoint: object = None) -> bool:
        """True (and the record advanced) when ``timestamp`` is fresh for ``stream``: not more than
        :data:`FUTURE_MAX_TICKS` ahead of ``now_ticks`` (our clock), and above the last accepted one
        or, for a new stream, at most a minute behind. ``source`` (the sender's address) and
        ``endpoint`` (who checks): the same timestamp from the same source within
        :data:`COPY_WINDOW_TICKS` is a copy, accepted once more by each other endpoint."""
        if timestamp > now_ticks + FUTURE_MAX_TICKS:
            return False
        last = self._last.get(stream)
        if last is None:
            if timestamp + NEW_STREAM_MAX_LAG_TICKS < now_ticks:
                return False
        elif timestamp <= last:
            if source is None or endpoint is None:
                return False
            self._expire(now_ticks)
            seen = self._copies.get((stream, timestamp, source))
            if seen is None or endpoint in seen:
                return False
            seen.add(endpoint)
            return True
        self._last[stream] = timestamp
        if source is not None and endpoint is not None:
            self._remember((stream, timestamp, source), endpoint, now_ticks)
        return True

    def _remember(self, key: tuple[Stream, int, object], endpoint: object, now_ticks: int) -> None:
        self._expire(now_ticks)
        if len(self._order) >= COPY_MEMO_MAX:
            self._copies.pop(self._order.popleft()[1], None)
        self._copies[key] = {endpoint}
        self._order.append((now_ticks, key))

    def _expire(self, now_ticks: int) -> None:
        order, limit = self._order, now_ticks - COPY_WINDOW_TICKS
        while order and (order[0][0] < limit or order[0][0] > now_ticks + COPY_WINDOW_TICKS):
            self._copies.pop(order.popleft()[1], None)


@dataclass
class SigningPolicy:
    """Verifies inbound frames against one key; see the module docstring for the rules.

    ``wall_clock`` returns Unix time in seconds (injected for tests); ``replay`` is the record of
    accepted timestamps (a new one per policy unless given).
    """

    key: bytes
    strict: bool = False
    protected: frozenset[int] = PROTECTED_MSG_IDS
    wall_clock: Callable[[], float] = time.time
    replay: ReplayRecord = field(default_factory=ReplayRecord, repr=False)

    def __post_init__(self) -> None:
        if len(self.key) != KEY_LEN:
            raise SigningKeyError(f"signing key must be {KEY_LEN} bytes, got {len(self.key)}")

    def check(self, msg: mavlink2.MAVLink_message, require: bool = True, *, source: object = None) -> Verdict:
        """Verdict for one decoded pymavlink message (uses its raw frame ``get_msgbuf()``).

        ``require=False`` (the vehicle's ``SIGNING_REQUIRE=0``) accepts unsigned frames of every
        type; a wrong signature or a replay is rejected whatever ``require`` says. ``source``: the
        sender's address, for the copy rule of :class:`ReplayRecord` (None: no copy is accepted).
        """
        buf = bytes(msg.get_msgbuf())
        signed = (
            len(buf) > SIGNATURE_BLOCK_LEN + 12
            and buf[0] == mavlink2.PROTOCOL_MARKER_V2
            and bool(buf[2] & mavlink2.MAVLINK_IFLAG_SIGNED)
        )
        if not signed:
            if require and (self.strict or msg.get_msgId() in self.protected):
                return Verdict.UNSIGNED_REJECTED
            return Verdict.UNSIGNED_ACCEPTED
        link_id = buf[-13]
        tlow, thigh = struct.unpack("<IH", buf[-12:-6])
        ts = tlow | (thigh << 32)
        expected = hashlib.sha256(self.key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, buf[-6:]):
            return Verdict.BAD_SIGNATURE
        stream = (link_id, msg.get_srcSystem(), msg.get_srcComponent())
        if not self.replay.accept(stream, ts, signing_timestamp(self.wall_clock()), source, id(self)):
            return Verdict.REPLAY
        return Verdict.SIGNED_OK
