"""Link liveness with hysteresis (pure; time injected).

A link is *lost* when no valid message arrived for ``timeout_s``; it is *up* again only after messages
have kept arriving for ``recover_s`` with no gap of ``timeout_s`` or more, so a link that drops every
other second does not flap up/lost at the message rate. Before the first message the state is
``NEVER`` (not heard yet: neither up nor lost).
"""

from __future__ import annotations

import enum
import math

__all__ = ["LinkState", "Liveness"]


class LinkState(enum.Enum):
    NEVER = "never"
    UP = "up"
    LOST = "lost"


class Liveness:
    """``on_message(t)`` for every valid message, ``update(t)`` once per tick; both return True when
    the state changed. ``lost_at_s``/``up_at_s``: when the last change happened (the loss is dated at
    the last message + ``timeout_s``, not at the tick that noticed it)."""

    __slots__ = ("_streak_start", "last_s", "lost_at_s", "recover_s", "state", "timeout_s", "up_at_s")

    def __init__(self, timeout_s: float, recover_s: float = 0.0) -> None:
        if not (timeout_s > 0 and math.isfinite(timeout_s)):
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if not (recover_s >= 0 and math.isfinite(recover_s)):
            raise ValueError(f"recover_s must be >= 0, got {recover_s}")
        self.timeout_s = float(timeout_s)
        self.recover_s = float(recover_s)
        self.state = LinkState.NEVER
        self.last_s: float | None = None
        self.lost_at_s: float | None = None
        self.up_at_s: float | None = None
        self._streak_start: float | None = None

    @property
    def up(self) -> bool:
        return self.state is LinkState.UP

    def age_s(self, t_s: float) -> float:
        """Seconds since the last valid message (inf before the first)."""
        return math.inf if self.last_s is None else t_s - self.last_s

    def on_message(self, t_s: float) -> bool:
        last = self.last_s
        if last is None or t_s - last >= self.timeout_s or self._streak_start is None:
            self._streak_start = t_s
        self.last_s = t_s
        if self.state is not LinkState.UP and t_s - self._streak_start >= self.recover_s:
            self.state = LinkState.UP
            self.up_at_s = t_s
            return True
        return False

    def update(self, t_s: float) -> bool:
        if self.state is LinkState.UP and self.last_s is not None and t_s - self.last_s > self.timeout_s:
            self.state = LinkState.LOST
            self.lost_at_s = self.last_s + self.timeout_s
            self._streak_start = None
            return True
        return False
