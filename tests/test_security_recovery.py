"""The schema's recovery rules on synthetic tick streams (50 Hz): stalls of the ground station and of
the fleet, mode changes against link loss, short losses, staged rejoin, ACE gating during
convergence, leader loss and return (issue 13, items 1-6).

Leader sysid 1, followers 2..5 = nodes 1..4.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable

import pytest

from gcs.control.topology import full, line
from gcs.security import (
    CommandMode,
    Decision,
    DecisionKind,
    Reset,
    ResyncReference,
    SecurityCommandError,
    SecurityConfig,
    SecurityConfigError,
    SecuritySchema,
    Status,
    TickObs,
    UseVirtualLeader,
    VehicleObs,
)
from protocol.ardupilot import PlaneMode

DT = 0.02
K = DecisionKind
GUIDED, LOITER = int(PlaneMode.GUIDED), int(PlaneMode.LOITER)
IDS = (1, 2, 3, 4, 5)


def make(**kw: object) -> SecuritySchema:
    args: dict[str, object] = {"lam_lo": 0.1, "lam_hi": 5.5, "rejoin_after_s": 1.5, "arm_after_s": 0.0,
                               "ace_holdoff_s": 2.0, "ace_threshold": 10.0, "ace_persist_s": 0.0,
                               "base": line(4)}
    args.update(kw)
    return SecuritySchema(SecurityConfig(leader_sysid=1, follower_sysids=(2, 3, 4, 5), **args))  # type: ignore[arg-type]


class Fleet:
    """A synthetic fleet on a 50 Hz clock: per vehicle the time of its last message (silent while
    ``cut``), its mode and the time of its last HEARTBEAT (1 Hz while heard), its error and entry."""

    def __init__(self, timeout_s: float = 0.25) -> None:
        self.t = 0.0
        self.timeout = timeout_s
        self.last = dict.fromkeys(IDS, 0.0)
        self.hb = dict.fromkeys(IDS, 0.0)
        self.mode = dict.fromkeys(IDS, GUIDED)
        self.error: dict[int, tuple[float, float]] = dict.fromkeys(IDS, (0.0, 0.0))
        self.entry = dict.fromkeys(IDS, 0.0)
        self.cut: set[int] = set()

    def obs(self, gap_s: float = DT) -> TickObs:
        vs = {}
        for s in IDS:
            age = self.t - self.last[s]
            up = age <= self.timeout
            vs[s] = VehicleObs(s, up, age, up and self.mode[s] == GUIDED, self.error[s], self.entry[s],
                               mode=self.mode[s], mode_age_s=self.t - self.hb[s])
        return TickObs(self.t, vs, gap_s=gap_s)

    def advance(self, dt: float) -> None:
        self.t = round(self.t + dt, 9)
        for s in IDS:
            if s not in self.cut:
                self.last[s] = self.t
                if self.t - self.hb[s] >= 1.0:
                    self.hb[s] = self.t


def fly(s: SecuritySchema, f: Fleet, until: float, each: Callable[[Fleet], None] | None = None
        ) -> list[Decision]:
    out: list[Decision] = []
    while f.t < until - 1e-9:
        f.advance(DT)
        if each is not None:
            each(f)
        out += s.tick(f.obs())
    return out


def kinds(ds: Iterable[Decision]) -> list[tuple[str, int | None]]:
    return [(d.kind.value, d.sysid) for d in ds]


# ------------------------------------------------------------------------------ common-mode outage
def test_a_stall_of_the_ground_station_is_one_outage_not_five_losses() -> None:
    """The service stalls 0.6 s (SIGSTOP): the tick after it sees every link 0.6 s old. One
    ``common_mode_outage`` (source gcs, its length), nobody lost, the graph untouched."""
    s, f = make(), Fleet()
    assert fly(s, f, 2.0) == []
    f.cut = set(IDS)
    f.t = round(f.t + 0.6, 9)  # nothing read, no tick for 0.6 s
    ds = list(s.tick(f.obs(gap_s=0.62)))
    assert ds == [] and s.outage is not None and s.outage[0] == "gcs"
    f.cut = set()
    ds += fly(s, f, 4.0)
    assert kinds(ds) == [("common_mode_outage", None)]
    d = ds[0]
    assert d.detail["source"] == "gcs" and d.detail["length_s"] == pytest.approx(0.62, abs=0.03)
    assert not d.changed and d.lost == () and "last valid message" not in d.reason
    assert all(s.status(x) is Status.ACTIVE for x in (2, 3, 4, 5)) and not s.virtual_leader


def test_a_drained_gcs_stall_is_one_outage_once_the_ticks_are_on_time_again() -> None:
    """The service read its queue before judging (every link fresh): one decision, once the ticks
    have been on time for outage_settle_s, naming the gap."""
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    f.advance(0.6)
    assert s.tick(f.obs(gap_s=0.6)) == ()
    ds = fly(s, f, 4.0)
    assert kinds(ds) == [("common_mode_outage", None)]
    assert ds[0].t_s == pytest.approx(2.6 + 0.02 + 0.2, abs=0.001)
    assert ds[0].detail["length_s"] == pytest.approx(0.62, abs=0.001)


def test_a_resumed_service_that_stalls_again_on_its_backlog_is_still_one_outage() -> None:
    """After a SIGSTOP the first tick itself can take 0.3 s (the backlog): the next tick is late
    again. Measured live before the settle rule: two outages for one 0.45 s stop."""
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    f.advance(0.3)
    assert s.tick(f.obs(gap_s=0.3)) == ()
    f.advance(0.32)
    assert s.tick(f.obs(gap_s=0.32)) == ()
    ds = fly(s, f, 2.68)  # three ticks on time, then the backlog stalls it once more
    f.advance(0.3)
    ds += s.tick(f.obs(gap_s=0.3))
    ds += fly(s, f, 4.0)
    assert kinds(ds) == [("common_mode_outage", None)]
    assert ds[0].detail["length_s"] == pytest.approx(0.3 + 0.32 + 0.06 + 0.3 + 0.02, abs=0.001)


def test_a_stall_of_the_fleet_is_one_outage_and_independent_losses_still_rewire() -> None:
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    f.cut = set(IDS)
    ds = fly(s, f, 2.6)
    assert ds == [] and s.outage is not None and s.outage[0] == "fleet"
    f.cut = set()
    ds = fly(s, f, 4.0)
    assert kinds(ds) == [("common_mode_outage", None)]
    d = ds[0]
    assert d.detail["source"] == "fleet" and d.detail["length_s"] == pytest.approx(0.6, abs=0.05)
    # observers restart from the measurements, the frozen leader gets the reference back
    assert d.actions == (*(Reset(x) for x in IDS), ResyncReference(0.0))
    # one follower alone: an independent loss, rewired as before
    f.cut = {4}
    ds = fly(s, f, 4.6)
    assert kinds(ds) == [("link_lost", 4)] and s.status(4) is Status.LOST


def test_a_fleet_outage_past_common_mode_max_falls_back_to_per_link_handling() -> None:
    s, f = make(common_mode_max_s=5.0), Fleet()
    fly(s, f, 2.0)
    f.cut = set(IDS)
    ds = fly(s, f, 7.5)
    assert kinds(ds)[0] == ("common_mode_outage", None) and ds[0].detail["fallback"] is True
    assert ds[0].t_s == pytest.approx(2.0 + 5.0, abs=0.1)
    assert sorted(kinds(ds[1:])) == [("leader_lost", 1), ("link_lost", 2), ("link_lost", 3),
                                      ("link_lost", 4), ("link_lost", 5)]


# ------------------------------------------------------------------------------------- modes
def test_an_operator_mode_change_is_a_mode_change_not_a_lost_link() -> None:
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    f.mode[3] = LOITER
    f.hb[3] = f.t  # its next HEARTBEAT says LOITER
    ds = fly(s, f, 3.0)
    assert kinds(ds) == [("mode_change", 3)]
    d = ds[0]
    assert d.actions == () and s.status(3) is Status.PARKED and d.parked == (3,)
    assert 2 in d.after.isolated and "LOITER" in d.reason
    assert "not commanded by this ground station" in d.reason
    assert d.detail["mode_name"] == "LOITER" and d.detail["commanded"] is False
    assert "link down" not in d.reason
    assert fly(s, f, 10.0) == []  # not fought, not rejoined by itself
    r = s.rejoin(f.t, 3)
    assert r.kind is K.OPERATOR_REJOIN and r.actions == (CommandMode(3, GUIDED), Reset(3))
    assert s.status(3) is Status.REJOINING


def test_isolate_then_rejoin_works_with_the_link_up() -> None:
    """``gcs cmd isolate 3; gcs cmd rejoin 3``: the isolation's LOITER is no lost link, the rejoin is
    accepted and commands GUIDED."""
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    s.isolate(f.t, 3)
    f.mode[3] = LOITER
    f.hb[3] = f.t
    assert fly(s, f, 3.0) == []
    d = s.rejoin(f.t, 3)
    assert d.actions == (CommandMode(3, GUIDED), Reset(3))
    f.mode[3] = GUIDED
    ds = fly(s, f, 5.0)
    assert kinds(ds) == [("rejoin_complete", 3)] and s.status(3) is Status.ACTIVE


def test_a_stale_mode_from_before_a_command_is_not_a_mode_change() -> None:
    """After we command GUIDED the vehicle's HEARTBEAT still says LOITER for up to a second."""
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    s.isolate(f.t, 3)
    f.mode[3] = LOITER
    f.hb[3] = f.t
    fly(s, f, 3.0)
    s.rejoin(f.t, 3)
    f.hb[3] = f.t  # a HEARTBEAT right after the command, still LOITER
    assert fly(s, f, 4.0) == []
    assert s.status(3) is Status.REJOINING


# ------------------------------------------------------------------------------------ short loss
def test_a_short_loss_costs_nothing() -> None:
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    f.cut = {4}
    ds = fly(s, f, 3.0)
    assert kinds(ds) == [("link_lost", 4)]
    f.cut = set()
    ds = fly(s, f, 6.0)
    assert kinds(ds) == [("link_restored", 4)]
    d = ds[0]
    assert not [a for a in d.actions if isinstance(a, CommandMode)] and d.actions == (Reset(4),)
    assert d.t_s - 3.0 < 0.2 and s.status(4) is Status.ACTIVE and d.after.edges == line(4).edges


def test_a_loss_longer_than_guid_timeout_is_a_staged_rejoin() -> None:
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    f.cut = {4}
    fly(s, f, 10.0)
    f.cut = set()
    f.mode[4] = LOITER  # it loitered by its GUID_TIMEOUT; the first HEARTBEAT after the return says so

    def far(fl: Fleet) -> None:
        fl.error[4] = (150.0, 0.0) if fl.t < 20.0 else (1.0, 0.5)
        if fl.t >= 11.6:
            fl.mode[4] = GUIDED  # our command took

    ds = fly(s, f, 25.0, far)
    assert kinds(ds) == [("rejoin", 4), ("rejoin_complete", 4)]
    rj, done = ds
    assert rj.t_s == pytest.approx(10.0 + 1.5, abs=0.1) and rj.actions == (CommandMode(4, GUIDED), Reset(4))
    # pinned to the leader only: node 3 has no edge, its neighbours 2 and 4 are bridged
    assert 3 in rj.after.pinned and all(3 not in e for e in rj.after.edges) and (2, 4) in rj.after.edges
    assert done.t_s == pytest.approx(21.0, abs=0.1) and done.after.edges == line(4).edges
    assert done.detail["convergence_s"] == pytest.approx(9.5, abs=0.2)


def test_rejoin_after_s_equal_to_guid_timeout_is_refused() -> None:
    with pytest.raises(SecurityConfigError, match="must differ from guid_timeout_s"):
        make(rejoin_after_s=3.0)


# ---------------------------------------------------------------------------------- ACE gating
def test_no_ace_isolation_of_a_follower_converging_after_its_rejoin() -> None:
    """Its window still holds the approach after rejoin_complete: not isolated; a real fault later
    (entries persistently over) is isolated."""
    s, f = make(ace_persist_s=1.0), Fleet()
    fly(s, f, 2.0)
    f.cut = {4}
    fly(s, f, 10.0)
    f.cut = set()
    f.mode[4] = LOITER

    def approach(fl: Fleet) -> None:
        if fl.t >= 11.6:
            fl.mode[4] = GUIDED
        fl.error[4] = (60.0, 0.0) if fl.t < 15.0 else (1.0, 0.0)
        fl.entry[4] = 400.0 if fl.t < 19.0 else 0.0  # the 5 s window flushes 5 s after the approach

    ds = fly(s, f, 30.0, approach)
    assert kinds(ds) == [("rejoin", 4), ("rejoin_complete", 4)]
    f.entry[4] = 400.0  # now a fault: persistently over the threshold
    ds = fly(s, f, 33.0)
    assert kinds(ds) == [("isolate", 4)] and ds[0].t_s == pytest.approx(31.0, abs=0.05)


def test_a_single_spike_over_the_threshold_is_not_persistent() -> None:
    s, f = make(ace_persist_s=1.0, base=full(4)), Fleet()
    fly(s, f, 3.0)
    ds = fly(s, f, 8.0, lambda fl: fl.entry.__setitem__(3, 400.0 if 4.0 <= fl.t < 4.5 else 0.0))
    assert ds == []


# -------------------------------------------------------------------------------- leader return
def test_leader_loss_then_return_recommands_it_and_hands_back() -> None:
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    f.cut = {1}
    ds = fly(s, f, 7.0)
    assert kinds(ds) == [("leader_lost", 1)] and ds[0].actions == (UseVirtualLeader(True),)
    f.cut = set()
    f.mode[1] = LOITER  # GUID_TIMEOUT
    ds = fly(s, f, 10.0)
    assert kinds(ds) == [("leader_restored", 1)]
    d = ds[0]
    assert d.t_s == pytest.approx(7.0 + 1.5, abs=0.1)
    assert d.actions == (CommandMode(1, GUIDED), Reset(1), ResyncReference(20.0), UseVirtualLeader(False))
    assert not s.virtual_leader
    # its HEARTBEAT still says LOITER inside the grace: no mode change; then GUIDED
    f.mode[1] = GUIDED
    assert fly(s, f, 30.0) == []


def test_leader_out_of_guided_with_its_link_up_is_a_mode_change_and_the_reference_is_flown() -> None:
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    f.mode[1] = LOITER
    f.hb[1] = f.t
    ds = fly(s, f, 3.0)
    assert kinds(ds) == [("mode_change", 1)] and ds[0].actions == (UseVirtualLeader(True),)
    assert s.virtual_leader and s.status(1) is Status.PARKED
    f.mode[1] = GUIDED  # an operator puts it back
    f.hb[1] = f.t
    ds = fly(s, f, 4.0)
    assert kinds(ds) == [("leader_restored", 1)]
    assert not [a for a in ds[0].actions if isinstance(a, CommandMode)]


def test_decision_reasons_after_a_stall_do_not_quote_a_fresh_last_message() -> None:
    s, f = make(common_mode_max_s=5.0), Fleet()
    fly(s, f, 2.0)
    f.cut = set(IDS)
    ds = fly(s, f, 8.0)
    for d in ds:
        m = [float(x) for x in re.findall(r"last valid message ([\d.]+) s ago", d.reason)]
        assert all(x > 1.0 for x in m), d.reason
    assert math.isfinite(ds[0].detail["length_s"])  # type: ignore[arg-type]


def test_a_rejoining_follower_that_does_not_converge_is_isolated_after_rejoin_timeout() -> None:
    s, f = make(rejoin_timeout_s=20.0), Fleet()
    fly(s, f, 2.0)
    f.cut = {4}
    fly(s, f, 8.0)
    f.cut = set()
    f.error[4] = (80.0, 0.0)  # never comes near its slot (actuators failed while it was away)
    ds = fly(s, f, 40.0)
    assert kinds(ds) == [("rejoin", 4), ("isolate", 4)]
    assert ds[1].t_s - ds[0].t_s == pytest.approx(20.0, abs=0.05) and "not converging" in ds[1].reason
    assert ds[1].actions == (CommandMode(4, LOITER),) and s.status(4) is Status.ISOLATED


def test_an_operator_rejoin_of_a_parked_leader_commands_guided_and_restores_it() -> None:
    s, f = make(), Fleet()
    fly(s, f, 2.0)
    f.mode[1] = LOITER
    f.hb[1] = f.t
    assert kinds(fly(s, f, 3.0)) == [("mode_change", 1)]
    d = s.rejoin(f.t, 1)
    assert d.kind is K.LEADER_RESTORED and d.actions[0] == CommandMode(1, GUIDED) and not s.virtual_leader
    f.hb[1] = f.t  # still LOITER inside the grace after our command: not a new mode change
    assert fly(s, f, 4.0) == []
    with pytest.raises(SecurityCommandError, match="in the formation already"):
        s.rejoin(f.t, 1)
