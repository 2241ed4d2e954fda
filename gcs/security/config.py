"""Configuration of the security schema: a frozen dataclass of plain numbers, checked on construction.

The service maps its pydantic configuration onto it; every check names the field it rejects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gcs.control.topology import PRESETS, Topology, TopologyError
from protocol.ardupilot import PlaneMode

from .rewiring import RULES
from .types import SecurityConfigError

__all__ = ["SecurityConfig"]


def _finite(name: str, v: object, *, lo: float | None = None, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise SecurityConfigError(f"{name}: expected a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise SecurityConfigError(f"{name}: must be finite, got {x}")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise SecurityConfigError(f"{name}: must be {'>' if lo_open else '>='} {lo}, got {x}")
    return x


def _sysid(name: str, v: object) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 255:
        raise SecurityConfigError(f"{name}: expected a MAVLink sysid 1..255, got {v!r}")
    return int(v)


@dataclass(frozen=True)
class SecurityConfig:
    """Thresholds, timings and rules of the schema.

    ``base``: the configured follower graph (node k = ``follower_sysids[k-1]``), valid and with no
    isolated node. ``lam_lo``/``lam_hi``: the eigenvalue interval the installed gain certifies.
    ``ace_threshold``: m^2 s, over the sliding window. ``dominance_share``: one follower's share of the
    summed entries above which it is the culprit (isolated) rather than the graph (densified).
    ``ace_holdoff_s``: no ACE decision this long after a change (topology, gain, virtual leader): the
    window must flush first. ``arm_after_s``: no ACE decision this long after the schema's first
    call (start transient). ``rejoin_after_s``: a lost link must be up this long before the vehicle
    rejoins (also the leader's restore delay). ``resynth_margin``: relative margin on the end of the
    interval a new spectrum pushes out. The defaults are placeholders of the right order (the paper's
    20 s ACE window); the service sets them from its own configuration.

    Stalls, modes and recovery: ``stall_gap_s``: a gap of the service's own tick longer than this is
    a stall of the ground station (a common-mode outage, source "gcs"); ``fleet_silence_s``: a link
    going down while every link that was up is silent at least this long is a stall of the fleet
    (source "fleet"; keep it below the link-loss detection time); ``outage_settle_s``: an outage is
    over once every link is back and the ticks are on time for this long; ``common_mode_max_s``: a
    common-mode outage lasting longer falls back to per-link handling (well past ``guid_timeout_s``:
    the vehicles are loitering by then). ``guid_timeout_s``: the vehicles' GUID_TIMEOUT, s (a link
    down for less cannot have put the vehicle in LOITER by itself). ``resume_radius_m``: a follower
    back in GUIDED within this of its slot resumes at once (``link_restored``) once its link has
    been up for ``restore_after_s``. ``rejoin_radius_m`` /
    ``rejoin_settle_s``: a REJOINING follower joins the graph once within the radius for the settle
    time; one still rejoining after ``rejoin_timeout_s`` is not converging and is isolated.
    ``ace_window_s``: the ACE window; a follower is out of the ACE rule for that long after it
    completed a rejoin or was reset (its entries hold the transient). ``ace_persist_s``: the ACE must
    stay over the threshold this long before the rule acts. ``mode_grace_s``: after we command a
    mode, another mode is not a mode change for this long. ``handback_s``: the followers' ramp from
    the virtual leader back to the returned leader.
    """

    leader_sysid: int
    follower_sysids: tuple[int, ...]
    base: Topology
    lam_lo: float
    lam_hi: float
    ace_threshold: float = 10.0
    dominance_share: float = 0.5
    ace_holdoff_s: float = 20.0
    arm_after_s: float = 20.0
    rejoin_after_s: float = 5.0
    rewire_rule: str = "bridge"
    dense_topology: str = "full"
    isolate_mode: int = int(PlaneMode.LOITER)
    reacquire_mode: int = int(PlaneMode.GUIDED)
    resynth_margin: float = 0.05
    stall_gap_s: float = 0.25
    fleet_silence_s: float = 0.1
    common_mode_max_s: float = 8.0
    outage_settle_s: float = 0.2
    guid_timeout_s: float = 3.0
    resume_radius_m: float = 10.0
    restore_after_s: float = 0.1
    rejoin_radius_m: float = 3.0
    rejoin_settle_s: float = 1.0
    rejoin_timeout_s: float = 120.0
    ace_window_s: float = 5.0
    ace_persist_s: float = 1.0
    mode_grace_s: float = 3.0
    handback_s: float = 20.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        leader = _sysid("leader_sysid", self.leader_sysid)
        try:
            followers = tuple(_sysid("follower_sysids", s) for s in self.follower_sysids)
        except TypeError as exc:
            raise SecurityConfigError(
                f"follower_sysids: expected a sequence of sysids, got {self.follower_sysids!r}"
            ) from exc
        if not followers:
            raise SecurityConfigError("follower_sysids: at least one follower is needed")
        if len(set(followers)) != len(followers):
            raise SecurityConfigError(f"follower_sysids: duplicate sysid in {list(followers)}")
        if leader in followers:
            raise SecurityConfigError(f"follower_sysids: the leader sysid {leader} is listed as a follower")
        if not isinstance(self.base, Topology):
            raise SecurityConfigError(f"base: expected a Topology, got {type(self.base).__name__}")
        if self.base.n != len(followers):
            raise SecurityConfigError(
                f"base: topology has {self.base.n} followers but follower_sysids lists {len(followers)}"
            )
        if self.base.isolated:
            raise SecurityConfigError(
                f"base: must list every follower; isolated nodes {sorted(self.base.isolated)} given"
            )
        try:
            self.base.validate()
        except TopologyError as exc:
            raise SecurityConfigError(f"base: {exc}") from exc
        lo = _finite("lam_lo", self.lam_lo, lo=0.0, lo_open=True)
        hi = _finite("lam_hi", self.lam_hi, lo=0.0, lo_open=True)
        if lo > hi:
            raise SecurityConfigError(f"lam_lo ({lo}) must not exceed lam_hi ({hi})")
        thr = _finite("ace_threshold", self.ace_threshold, lo=0.0, lo_open=True)
        share = _finite("dominance_share", self.dominance_share, lo=0.0, lo_open=True)
        if share > 1.0:
            raise SecurityConfigError(f"dominance_share: must be in (0, 1], got {share}")
        margin = _finite("resynth_margin", self.resynth_margin, lo=0.0)
        if margin >= 1.0:
            raise SecurityConfigError(f"resynth_margin: must be in [0, 1), got {margin}")
        if self.rewire_rule not in RULES:
            raise SecurityConfigError(f"rewire_rule: expected one of {RULES}, got {self.rewire_rule!r}")
        if self.dense_topology not in PRESETS:
            raise SecurityConfigError(
                f"dense_topology: expected one of {PRESETS}, got {self.dense_topology!r}"
            )
        for name in ("isolate_mode", "reacquire_mode"):
            m = getattr(self, name)
            if isinstance(m, bool) or not isinstance(m, int) or not 0 <= m <= 255:
                raise SecurityConfigError(f"{name}: expected an ArduPlane custom mode number, got {m!r}")
            set_(self, name, int(m))
        set_(self, "leader_sysid", leader)
        set_(self, "follower_sysids", followers)
        for name, v in (("lam_lo", lo), ("lam_hi", hi), ("ace_threshold", thr),
                        ("dominance_share", share), ("resynth_margin", margin)):
            set_(self, name, v)
        for name in ("ace_holdoff_s", "arm_after_s", "rejoin_after_s", "rejoin_settle_s", "ace_window_s",
                     "restore_after_s", "rejoin_timeout_s", "outage_settle_s",
                     "ace_persist_s", "mode_grace_s", "handback_s"):
            set_(self, name, _finite(name, getattr(self, name), lo=0.0))
        for name in ("stall_gap_s", "fleet_silence_s", "common_mode_max_s", "guid_timeout_s",
                     "resume_radius_m", "rejoin_radius_m"):
            set_(self, name, _finite(name, getattr(self, name), lo=0.0, lo_open=True))
        if abs(self.rejoin_after_s - self.guid_timeout_s) < 0.5:
            # equal, a rejoin races the vehicle's own GUID_TIMEOUT: it is commanded back to GUIDED
            # just as it drops to LOITER (or just after), and the outcome depends on tick timing
            raise SecurityConfigError(
                f"rejoin_after_s ({self.rejoin_after_s:g}) must differ from guid_timeout_s "
                f"({self.guid_timeout_s:g}) by at least 0.5 s")
        if self.common_mode_max_s <= self.guid_timeout_s:
            raise SecurityConfigError(
                f"common_mode_max_s ({self.common_mode_max_s:g}) must exceed guid_timeout_s "
                f"({self.guid_timeout_s:g}): the fall-back to per-link handling comes after the vehicles' "
                "own failsafe")

    @property
    def n(self) -> int:
        """Number of followers."""
        return len(self.follower_sysids)

    @property
    def interval(self) -> tuple[float, float]:
        return (self.lam_lo, self.lam_hi)
