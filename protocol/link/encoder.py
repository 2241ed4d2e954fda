"""Outgoing frames of one MAVLink endpoint: encoding with the sequence number and signing timestamp.

One :class:`Encoder` per sending (sysid, compid) endpoint, around its codec
(:func:`protocol.mavlink.make_codec`; signs when it holds a key). Two ways to encode, byte for byte
the same frame:

* :meth:`Encoder.encode` -- a pymavlink message object (``msg.pack``);
* :meth:`Encoder.frame` -- the fast path of :class:`protocol.mavlink.FrameEncoder`: the fields in the
  message constructor's order, no message object (the vehicles' telemetry hot path).

Both advance the MAVLink sequence number (mod 256) once per frame, which receivers use to count
lost frames (:class:`protocol.link.peers.LinkQuality`).
"""

from __future__ import annotations

from protocol.mavlink import FrameEncoder, mavlink2, signing_timestamp

__all__ = ["Encoder"]


class Encoder:
    """Encodes frames for one endpoint; ``codec`` is its pymavlink codec (``srcSystem``,
    ``srcComponent``, ``seq`` and the signing state live there)."""

    __slots__ = ("codec",)

    def __init__(self, codec: mavlink2.MAVLink) -> None:
        self.codec = codec

    @property
    def seq(self) -> int:
        """Sequence number of the next frame."""
        return int(self.codec.seq)

    @property
    def signing(self) -> bool:
        """True when outgoing frames are signed."""
        return bool(self.codec.signing.sign_outgoing)

    def encode(self, msg: mavlink2.MAVLink_message) -> bytes:
        """One frame of ``msg`` (signed if the codec signs); advances the sequence number."""
        codec = self.codec
        buf: bytes = msg.pack(codec)
        codec.seq = (codec.seq + 1) % 256
        return buf

    def frame(self, frame_encoder: FrameEncoder, *fields: float) -> bytes:
        """One frame packed by ``frame_encoder`` from constructor-order ``fields``; the bytes
        :meth:`encode` gives for ``cls(*fields)``. Advances the sequence number."""
        codec = self.codec
        buf = frame_encoder.pack(codec, *fields)
        codec.seq = (codec.seq + 1) % 256
        return buf

    def refresh_timestamp(self, unix_s: float) -> None:
        """Keep the signing timestamp at least at the wall clock (no-op when not signing).

        pymavlink only increments it by one tick per frame, which falls behind real time; a
        receiver that starts later would then reject our stream as more than a minute old.
        """
        signing = self.codec.signing
        if signing.sign_outgoing:
            signing.timestamp = max(signing.timestamp, signing_timestamp(unix_s))
