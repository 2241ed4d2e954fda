"""SecurityDriver: the schema's decisions carried out on a real FormationLoop over vehicle views (no
sockets: an ideal fleet that flies exactly its setpoints, a fake clock, mode commands recorded).

Checked: the graph installed, mode commands issued (and not issued), observers reset, the virtual
leader and the followers' errors against the reference, the leader's return (GUIDED, phase re-sync,
hand-back without a step), and re-synthesis: installed only when the synthesis is optimal.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
import pytest

from gcs.control.topology import Topology, full, preset
from gcs.links.liveness import Liveness
from gcs.links.vehicle_view import PositionSample, VehicleView
from gcs.security import DecisionKind, Resynthesize, Status
from gcs.service.config import build_serve_config
from gcs.service.formation_loop import FormationLoop
from gcs.service.security_driver import SecurityDriver
from protocol.ardupilot import PlaneMode

GUIDED, LOITER = int(PlaneMode.GUIDED), int(PlaneMode.LOITER)
DT = 0.02
K = DecisionKind


class Rig:
    """An ideal fleet (each vehicle is where its last setpoint said) under a SecurityDriver."""

    def __init__(self, n_followers: int = 4, topology: str = "full") -> None:
        self.sysids = list(range(1, 2 + n_followers))
        cfg = build_serve_config({"fleet": {"leader": 1, "followers": self.sysids[1:]},
                                  "security": {"event_log": None}, "bus": {"enabled": False}})
        ctl = cfg.control
        self.loop = FormationLoop(self.sysids, offsets_ne_m=ctl.offsets_ne_m(n_followers),
                                  topology=preset(topology, n_followers), omega_rad_s=ctl.omega_rad_s,
                                  radius_m=ctl.radius_m, rate_hz=50.0, link_timeout_s=0.25)
        self.views = {s: VehicleView(s, Liveness(0.25, 0.0)) for s in self.sysids}
        self.t = 0.0
        self.cut: set[int] = set()
        self.frozen: set[int] = set()  # heard, but not flying our setpoints (loitering)
        self.modes_cmd: list[tuple[int, int]] = []
        self.decisions: list[Any] = []
        speed = ctl.omega_rad_s * ctl.radius_m
        off = ctl.offsets_ne_m(n_followers)
        for i, s in enumerate(self.sysids):
            dn, de = (0.0, 0.0) if i == 0 else off[i - 1]
            self._hear(s, (dn, de), (0.0, speed), heartbeat=True)
        self.loop.start(self.views, self.t)
        self.driver = SecurityDriver(cfg, self.loop, self.views, set_mode=self._set_mode, spawn=self._spawn,
                                     on_decision=self.decisions.append, clock=lambda: self.t)

    @staticmethod
    def _set_mode(sysid: int, mode: int) -> tuple[int, int]:
        return (sysid, mode)  # what the service would await; the rig's spawn records it

    def _spawn(self, job: Any) -> None:
        self.modes_cmd.append(job)

    def _hear(self, s: int, pos: tuple[float, float], vel: tuple[float, float], heartbeat: bool = False
              ) -> None:
        v = self.views[s]
        v.sample = PositionSample((pos[0], pos[1], -100.0), (vel[0], vel[1], 0.0), int(self.t * 1000),
                                  self.t, self.t)
        v.liveness.on_message(self.t)
        if heartbeat or round(self.t / DT) % 50 == 0:
            v.heartbeats += 1
            if v.mode is None:
                v.mode = GUIDED

    def step(self, seconds: float) -> list[Any]:
        out: list[Any] = []
        for _ in range(round(seconds / DT)):
            for v in self.views.values():
                v.liveness.update(self.t)
            sps, snap = self.loop.tick(self.t, self.t, self.views)
            self.snap = snap
            out += self.driver.tick(snap, DT)
            by = {sp.sysid: sp for sp in sps}
            self.t = round(self.t + DT, 9)
            for s, v in self.views.items():
                if s in self.cut:
                    continue
                sp = by.get(s)
                if sp is not None and s not in self.frozen:
                    e = sp.extrapolated(self.t)
                    self._hear(s, e.pos_ned_m[:2], e.vel_ned_mps[:2])
                else:  # not flown: holds its course
                    smp = v.sample
                    assert smp is not None
                    p = smp.extrapolated_ne(self.t)
                    self._hear(s, p, smp.vel_ned_mps[:2])
        return out

    def err(self, s: int) -> float:
        v = next(v for v in self.snap.vehicles if v.sysid == s)
        return math.hypot(*v.error_m)


@pytest.fixture(scope="module")
def warm() -> None:
    Rig()  # the default design is computed (and cached) once


def test_mode_change_parks_without_fighting_and_operator_rejoin_commands_guided(warm: None) -> None:
    r = Rig()
    assert r.step(1.0) == []
    r.views[3].mode = LOITER
    r.views[3].heartbeats += 1
    r.frozen.add(3)
    ds = r.step(0.2)
    assert [(d.kind, d.sysid) for d in ds] == [(K.MODE_CHANGE, 3)]
    assert r.loop.status[3] is Status.PARKED and 2 in r.loop.topology.isolated
    assert r.loop.topology == r.driver.schema.topology
    assert r.modes_cmd == []  # not fought
    assert not [v for v in r.snap.vehicles if v.sysid == 3 and v.flown]
    r.step(1.0)
    r.views[3].mode = GUIDED  # (the vehicle honours the command below)
    r.frozen.discard(3)
    xhat_before = r.loop.ctl.xhat[2].copy()
    d = r.driver.rejoin(r.t, 3)
    assert d.kind is K.OPERATOR_REJOIN and r.modes_cmd == [(3, GUIDED)]
    assert r.loop.status[3] is Status.REJOINING
    # reset from its measurement: the observer now sits on the measured position
    meas = np.asarray(r.views[3].sample.extrapolated_ne(r.t)) - r.loop.centre_ne
    assert np.allclose(r.loop.ctl.out.position(r.loop.ctl.xhat[2]), meas)
    assert not np.allclose(xhat_before, r.loop.ctl.xhat[2])
    # pinned to the leader only: node 2's H row is the pin alone
    H = r.loop.ctl.H
    assert H[1, 1] == 1.0 and np.count_nonzero(H[1]) == 1 and np.count_nonzero(H[:, 1]) == 1
    ds = r.step(3.0)
    assert (K.REJOIN_COMPLETE, 3) in [(d.kind, d.sysid) for d in ds]
    assert r.loop.topology == full(4)


def test_leader_loss_flies_the_reference_and_its_return_is_handed_back_without_a_step(warm: None) -> None:
    r = Rig()
    r.step(1.0)
    r.cut.add(1)
    ds = r.step(5.0)
    assert [(d.kind, d.sysid) for d in ds] == [(K.LEADER_LOST, 1)] and r.loop.ctl.virtual_leader
    # the followers fly the reference, and their errors are against it (not a frozen leader sample)
    assert max(r.err(s) for s in (2, 3, 4, 5)) < 0.5
    slot2 = np.asarray(next(v for v in r.snap.vehicles if v.sysid == 2).slot_ne_m) - r.loop.centre_ne
    ref = r.loop.ctl.out.position(r.loop.ctl.reference_state())
    assert np.linalg.norm(slot2 - (ref + r.loop.h_ne[0])) < 1.0  # one tick of motion
    # back, loitering 80 m off its reference: commanded to GUIDED, phase re-synced, handed back
    smp = r.views[1].sample
    assert smp is not None
    r.views[1].mode = LOITER
    r.cut.discard(1)
    r._hear(1, (smp.pos_ned_m[0] + 80.0, smp.pos_ned_m[1]), smp.vel_ned_mps[:2], heartbeat=True)
    r.frozen.add(1)
    sp_before = None
    out: list[Any] = []
    for _ in range(round(2.0 / DT)):
        out += r.step(DT)
        if not out:
            sp_before = r.loop.last.sp_pos[1:].copy() if r.loop.last is not None else None
        elif sp_before is not None:
            break
    assert [(d.kind, d.sysid) for d in out] == [(K.LEADER_RESTORED, 1)]
    assert (1, GUIDED) in r.modes_cmd and not r.loop.ctl.virtual_leader and r.loop.ctl.handing_back
    # the reference's phase now sits on the leader
    lead = np.asarray(r.views[1].sample.extrapolated_ne(r.t)) - r.loop.centre_ne
    v = r.loop.ctl.v
    assert abs(math.atan2(lead[1], lead[0]) - math.atan2(v[1], v[0])) < 0.02
    # no step in the followers' setpoints at the hand-back (one tick of motion: ~0.6 m)
    r.step(DT)
    assert r.loop.last is not None and sp_before is not None
    jump = np.linalg.norm(r.loop.last.sp_pos[1:] - sp_before, axis=1)
    assert jump.max() < 2.0, jump


def test_resynthesis_is_installed_only_when_optimal(warm: None, monkeypatch: pytest.MonkeyPatch) -> None:
    """Six followers on a full graph: eigenvalues 1 and 7, outside the certified [0.1, 5.5]. The
    decision asks for a re-synthesis; the driver runs it off the tick and installs the new gain when
    optimal (gain_updated, interval covers 7); a failed one (gain_failed) leaves the gain alone."""
    async def main() -> None:
        r = Rig(6, topology="line")
        r.step(0.2)
        K0 = r.loop.ctl.law
        d = r.driver.set_topology(r.t, "full")
        (rs,) = [a for a in d.actions if isinstance(a, Resynthesize)]
        assert not d.covered and rs.lam_hi >= 7.0
        for _ in range(200):
            await asyncio.sleep(0.05)
            if r.decisions[-1].kind in (K.GAIN_UPDATED, K.GAIN_FAILED):
                break
        last = r.decisions[-1]
        assert last.kind is K.GAIN_UPDATED and last.covered and last.interval[1] >= 7.0
        assert r.loop.ctl.law is not K0 and r.loop.design.ok
        # now a failing synthesis: the gain stays
        import gcs.control.design.design_cache as dc

        class Failed:
            ok, status = False, "infeasible"

        monkeypatch.setattr(dc, "cached_frftc_design", lambda *a, **k: Failed())
        design, law = r.loop.design, r.loop.ctl.law
        d = r.driver.set_topology(r.t, Topology(6, ((1, 2), (2, 3), (3, 4), (4, 5), (5, 6)), (1,)))
        assert [a for a in d.actions if isinstance(a, Resynthesize)]
        for _ in range(100):
            await asyncio.sleep(0.02)
            if r.decisions[-1].kind in (K.GAIN_UPDATED, K.GAIN_FAILED):
                break
        assert r.decisions[-1].kind is K.GAIN_FAILED and "infeasible" in r.decisions[-1].reason
        assert r.loop.design is design and r.loop.ctl.law is law

    asyncio.run(main())


def test_a_rejoin_from_150_m_off_drags_no_neighbour_more_than_2_m(warm: None) -> None:
    """Follower 5 comes back loitering 150 m off its slot: its staged rejoin (pinned to the leader
    only) converges it without moving the others' setpoints (ideal fleet: their error is the drag)."""
    r = Rig()
    r.step(1.0)
    r.cut.add(5)
    ds = r.step(5.0)
    assert [(d.kind, d.sysid) for d in ds] == [(K.LINK_LOST, 5)]
    smp = r.views[5].sample
    assert smp is not None
    r.cut.discard(5)
    r.frozen.add(5)
    r.views[5].mode = LOITER
    r._hear(5, (smp.pos_ned_m[0] - 150.0, smp.pos_ned_m[1]), smp.vel_ned_mps[:2], heartbeat=True)
    drag = 0.0
    kinds: list[Any] = []
    for _ in range(round(40.0 / DT)):
        ds = r.step(DT)
        kinds += [(d.kind, d.sysid) for d in ds]
        if (5, GUIDED) in r.modes_cmd and 5 in r.frozen:
            r.views[5].mode = GUIDED  # the command took: it flies its setpoints again
            r.frozen.discard(5)
        drag = max(drag, *(r.err(s) for s in (2, 3, 4)))
        if (K.REJOIN_COMPLETE, 5) in kinds:
            break
    assert kinds[:1] == [(K.REJOIN, 5)] and (K.REJOIN_COMPLETE, 5) in kinds, kinds
    print(f"rejoin from 150 m: neighbours' worst error {drag:.3f} m")
    # the issue's bound is 2 m live; in an ideal fleet a pin-only rejoin leaves the neighbours' setpoints
    # untouched (measured 0.001 m; with the rejoining node's edges at once: 0.62 m)
    assert drag < 0.05


def test_the_position_stream_is_requested_again_when_it_stops_while_the_link_lives(warm: None) -> None:
    """The service's ``FleetAcquisition.keep_streams``: a vehicle heard (HEARTBEATs keep its link up)
    but without a LOCAL_POSITION_NED for over 1 s gets SET_MESSAGE_INTERVAL again, at most every 2 s."""
    from gcs.service.runner import LiveService

    cfg = build_serve_config({"link": {"listen": "127.0.0.1:0", "forward": None, "tlog_dir": None},
                              "security": {"event_log": None}, "bus": {"enabled": False}})
    svc = LiveService(cfg, say=lambda line: None, clock=lambda: 0.0)
    asked: list[Any] = []

    def spawn(coro: Any) -> None:
        asked.append(coro.cr_frame.f_locals["sysid"])
        coro.close()

    svc.spawn = spawn  # type: ignore[method-assign]
    for s, v in svc.link.views.items():
        v.sample = PositionSample((0.0, 0.0, -100.0), (30.0, 0.0, 0.0), 0, 10.0 if s != 3 else 8.5, 10.0)
        for t in (9.8, 9.9, 10.0):  # up after link_recover_s of messages
            v.liveness.on_message(t)
    svc.acquisition.keep_streams(10.2)
    assert asked == [3]  # 1.7 s without a position, link up
    svc.acquisition.keep_streams(11.0)
    assert asked == [3]  # not again within 2 s
    svc.acquisition.keep_streams(12.5)
    assert sorted(asked) == [1, 2, 3, 3, 4, 5]  # now everyone's positions are 2.5 s old
    svc.link.views[2].liveness.update(20.0)  # link lost: nothing to ask of it
    asked.clear()
    svc.acquisition.keep_streams(20.0)
    assert 2 not in asked


def test_the_published_topology_lists_the_lost_and_the_parked(warm: None) -> None:
    """The bus's topology message names the lost followers and, as isolated, the isolated and parked
    ones (the schema's Status values are lower case)."""
    from types import SimpleNamespace

    from gcs.service.bus_bridge import BusBridge

    r = Rig()
    r.step(0.5)
    r.cut.add(4)
    r.views[3].mode = LOITER
    r.views[3].heartbeats += 1
    r.frozen.add(3)
    r.step(0.5)
    r.driver.isolate(r.t, 5)
    assert [r.driver.schema.status(s) for s in (3, 4, 5)] == [Status.PARKED, Status.LOST, Status.ISOLATED]
    sent: list[Any] = []
    bus = SimpleNamespace(publish_topology=sent.append)
    svc = SimpleNamespace(cfg=build_serve_config({}), security=r.driver, loop=r.loop)
    BusBridge(svc, bus, None, wall_clock=lambda: 0.0).publish_topology(r.t)  # type: ignore[arg-type]
    (msg,) = sent
    assert msg.lost == [4] and msg.isolated == [3, 5]
