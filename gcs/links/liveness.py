"""Link liveness with hysteresis and an adaptive silence limit (pure; time injected).

A link is *lost* when no valid message arrived for ``timeout_s``; it is *up* again only after messages
have kept arriving for ``recover_s`` with no gap of ``timeout_s`` or more, so a link that drops every
other second does not flap up/lost at the message rate. Before the first message the state is
``NEVER`` (not heard yet: neither up nor lost).

``timeout_s`` is fixed unless an ``adaptive`` :class:`gcs.links.gap_model.GapModelConfig` is given:
then the constructor's ``timeout_s`` is the model's ``ceiling_s`` (the limit until the fit exists, and
never exceeded unless the link's statistics demand more, up to ``max_s``) and the limit follows the
link's own measured inter-arrival gaps (:class:`gcs.links.gap_model.GapModel`: a geometric tail fitted
to a window of recent gaps). Only the gaps between arrivals of a live link feed the
model (a gap at or past the limit is an outage, not a sample), and the loss is judged on the last
arrival's time, never on when ``update`` looked: a late ``update`` dates the loss at ``last_s +
timeout_s`` and a message that arrived before it keeps the link up.
"""

from __future__ import annotations

import dataclasses
import enum
import math

from gcs.links.gap_model import GapModel, GapModelConfig

__all__ = ["LinkState", "Liveness"]


class LinkState(enum.Enum):
    NEVER = "never"
    UP = "up"
    LOST = "lost"


class Liveness:
    """``on_message(t)`` for every valid message, ``update(t)`` once per tick; both return True when
    the state changed. ``lost_at_s``/``up_at_s``: when the last change happened (the loss is dated at
    the last message + ``timeout_s``, not at the tick that noticed it). ``timeout_s``: the current
    silence limit, s (fixed, or the adaptive model's)."""

    __slots__ = ("_fixed_s", "_streak_start", "last_s", "lost_at_s", "model", "recover_s", "state",
                 "up_at_s")

    def __init__(self, timeout_s: float, recover_s: float = 0.0, *,
                 adaptive: GapModelConfig | None = None) -> None:
        if not (timeout_s > 0 and math.isfinite(timeout_s)):
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if not (recover_s >= 0 and math.isfinite(recover_s)):
            raise ValueError(f"recover_s must be >= 0, got {recover_s}")
        self._fixed_s = float(timeout_s)
        self.recover_s = float(recover_s)
        #: the adaptive model (None: the fixed timeout_s); its ceiling_s is timeout_s
        self.model: GapModel | None = None
        if adaptive is not None:
            to = float(timeout_s)
            self.model = GapModel(dataclasses.replace(
                adaptive, ceiling_s=to, floor_s=min(adaptive.floor_s, to), max_s=max(adaptive.max_s, to)))
        self.state = LinkState.NEVER
        self.last_s: float | None = None
        self.lost_at_s: float | None = None
        self.up_at_s: float | None = None
        self._streak_start: float | None = None

    @property
    def timeout_s(self) -> float:
        m = self.model
        return self._fixed_s if m is None else m.timeout_s

    @property
    def up(self) -> bool:
        return self.state is LinkState.UP

    def age_s(self, t_s: float) -> float:
        """Seconds since the last valid message (inf before the first)."""
        return math.inf if self.last_s is None else t_s - self.last_s

    def on_message(self, t_s: float) -> bool:
        last = self.last_s
        timeout = self.timeout_s
        if last is None or t_s - last >= timeout or self._streak_start is None:
            self._streak_start = t_s
        elif self.model is not None:
            self.model.add(t_s - last)  # a live gap (an outage's gap is not a sample)
        self.last_s = t_s
        if self.state is not LinkState.UP and t_s - self._streak_start >= self.recover_s:
            self.state = LinkState.UP
            self.up_at_s = t_s
            return True
        return False

    def update(self, t_s: float) -> bool:
        if self.state is LinkState.UP and self.last_s is not None:
            timeout = self.timeout_s
            if t_s - self.last_s > timeout:
                self.state = LinkState.LOST
                self.lost_at_s = self.last_s + timeout
                self._streak_start = None
                return True
        return False
