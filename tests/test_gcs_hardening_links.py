"""The ground station's link against hostile and broken input (issue 14, items 1-3), without sockets.

A :class:`FleetLink`'s receive handler is fed frames as a socket would (data, source address, arrival
time) by five simulated vehicles flying the formation exactly; the :class:`FormationLoop` flies on the
views and the setpoints go out through the link's real send path into a recording endpoint. Extreme
values in every field the ground station reads (and some it ignores) arrive from a vehicle's own
address, signed and unsigned; a second address claims a sysid. Pure parts (gate, pinning, envelope,
throttle) are tested on their own first.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

from gcs.control import topology as topo
from gcs.links.envelope import SetpointEnvelope
from gcs.links.fleet_link import FleetLink
from gcs.links.gate import GateLimits, TelemetryGate
from gcs.links.pinning import AddressPin, PinLimits
from gcs.links.throttle import Throttle
from gcs.service.formation_loop import FormationLoop
from protocol.link import DatagramParser, Encoder
from protocol.mavlink import make_codec
from protocol.mavlink import mavlink2 as ml

OMEGA, R, DT = math.pi / 20, 200.0, 0.02
SYSIDS = [1, 2, 3, 4, 5]
OFFSETS = [(10.0 * i, 10.0 * i) for i in range(1, 5)]
KEY = bytes(range(1, 33))
WALL0 = 1.8e9
GUIDED = 15
EXTREMES = [3e38, -3e38, 1e9, -1e9, 5e-324, 1e-310, math.nan, math.inf, -math.inf]


# ------------------------------------------------------------------------------------------- gate
def _stream(gate: TelemetryGate, t0: float, t1: float, *, v: float = 31.4, off: float = 0.0) -> list[bool]:
    out = []
    t = t0
    while t < t1 - 1e-9:
        out.append(gate.check((v * t + off, 0.0, -100.0), (v, 0.0, 0.0), t, t).accepted)
        t = round(t + DT, 6)
    return out


def test_gate_accepts_straight_flight_and_rejects_a_jump_and_a_24_ms_burst() -> None:
    g = TelemetryGate(GateLimits())
    assert all(_stream(g, 0.0, 2.0))
    assert not g.check((31.4 * 2.0 + 50.0, 0.0, -100.0), (31.4, 0.0, 0.0), 2.0, 2.0).accepted
    assert not g.check((31.4 * 2.02 + 50.0, 0.0, -100.0), (31.4, 0.0, 0.0), 2.02, 2.02).accepted
    assert all(_stream(g, 2.04, 3.0))  # the burst is over: the real track goes on, never the burst
    assert g.rejected == 2 and g.reasons == {"position_jump": 2}
    assert not g.check((1e9, 0.0, -100.0), (31.4, 0.0, 0.0), 3.0, 3.0).accepted
    assert not g.check((31.4 * 3.02, 0.0, -100.0), (200.0, 0.0, 0.0), 3.02, 3.02).accepted  # speed
    assert not g.check((31.4 * 3.04, 0.0, -100.0), (31.4, 12.0, 0.0), 3.04, 3.04).accepted  # 500 m/s^2


def test_gate_believes_a_jump_that_persists_for_persist_s() -> None:
    lim = GateLimits(persist_s=0.5)
    g = TelemetryGate(lim)
    _stream(g, 0.0, 1.0)
    verdicts = _stream(g, 1.0, 2.0, off=80.0)  # a real 80 m step (e.g. an estimator reset) that stays
    first = verdicts.index(True)
    assert 0.5 / DT <= first <= 0.5 / DT + 2, verdicts
    assert all(verdicts[first:]) and g.regimes == 1


def test_gate_rejects_a_forged_clock_and_flags_a_vehicle_that_keeps_failing() -> None:
    lim = GateLimits(suspect_rejects=5, suspect_window_s=2.0)
    g = TelemetryGate(lim)
    _stream(g, 0.0, 1.0)
    # the same position, dated 30 s later by its own time_boot: it must not stretch the interval
    assert g.check((31.4 * 1.0 + 500.0, 0.0, -100.0), (31.4, 0.0, 0.0), 31.0, 1.0).reason == "clock"
    assert not g.suspect(1.0)
    for k in range(5):
        g.check((1e9, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0 + k * DT, 1.0 + k * DT)
    assert g.suspect(1.1)
    assert not g.suspect(3.2)  # a window without rejections clears the flag


# ---------------------------------------------------------------------------------------- pinning
A, B, C = ("127.0.0.1", 5001), ("127.0.0.1", 6002), ("127.0.0.1", 7003)


def test_pin_learns_once_and_counts_a_second_address() -> None:
    pin = AddressPin(PinLimits())
    assert pin.check(A, 0.0).accept
    for k in range(100):  # 100 Hz heartbeats from elsewhere while the vehicle streams
        assert not pin.check(B, 0.01 * k).accept
        assert pin.check(A, 0.01 * k + 0.005, position=True).accept
    assert pin.addr == A and pin.duplicates == 100


def test_pin_moves_only_after_the_old_address_is_silent_and_positions_stream_from_the_new() -> None:
    pin = AddressPin(PinLimits(switch_silent_s=1.0, switch_min_frames=10, switch_min_span_s=0.5))
    pin.check(A, 0.0)
    # heartbeats alone, the old address silent for 5 s: never a move
    assert not any(pin.check(B, 0.01 * k).moved for k in range(500))
    moved_at = None
    for k in range(200):  # a position stream from C (a restarted vehicle)
        t = 5.0 + 0.02 * k
        if pin.check(C, t, position=True).moved:
            moved_at = t
            break
    assert moved_at is not None and 5.5 <= moved_at <= 5.6 and pin.addr == C


def test_pin_a_stream_while_the_pinned_address_talks_never_moves_and_signed_moves_at_once() -> None:
    pin = AddressPin(PinLimits())
    pin.check(A, 0.0)
    for k in range(1000):
        pin.check(A, 0.02 * k, position=True)
        assert not pin.check(B, 0.02 * k + 0.01, position=True).accept
    assert pin.addr == A
    assert pin.check(C, 30.0, signed=True).moved and pin.addr == C


# --------------------------------------------------------------------------------- envelope, throttle
def test_envelope_clamps_far_setpoints_and_drops_non_finite_ones() -> None:
    env = SetpointEnvelope.for_formation((-200.0, 0.0), 200.0, OFFSETS, margin_m=300.0, speed_max_mps=45.0,
                                         accel_max_mps2=15.0)
    b = env.bound((1e9, 0.0, -100.0), (3e38, 3e38, 0.0), (1e30, 0.0, 0.0), 0.3)
    assert b is not None and b.clamped
    assert math.hypot(b.pos_ned_m[0] + 200.0, b.pos_ned_m[1]) == pytest.approx(env.reach_m)
    assert math.hypot(*b.vel_ned_mps) == pytest.approx(45.0) and math.hypot(*b.acc_ned_mps2) <= 15.0 + 1e-9
    ok = env.bound((0.0, 10.0, -100.0), (30.0, 0.0, 0.0), (0.0, 4.0, 0.0), 0.0)
    assert ok is not None and not ok.clamped and ok.pos_ned_m == (0.0, 10.0, -100.0)
    assert env.bound((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0) is None


def test_throttle_reports_the_first_at_once_then_one_summary_per_period() -> None:
    th = Throttle(period_s=10.0)
    got = [th.hit("k", 0.1 * i) for i in range(250)]  # 25 s at 10/s
    reported = [(i, n) for i, n in enumerate(got) if n is not None]
    assert reported == [(0, 1), (100, 100), (200, 100)]


# ------------------------------------------------------------------------------ the link + the law
def _circle(i: int, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    ang = OMEGA * t
    pos = (R * math.cos(ang) - R + 10.0 * i, R * math.sin(ang) + 10.0 * i, -100.0)
    vel = (-R * OMEGA * math.sin(ang), R * OMEGA * math.cos(ang), 0.0)
    return pos, vel


@dataclass
class _Endpoint:
    """Records what the link sends (the socket's place)."""

    sent: list[tuple[bytes, tuple[str, int]]] = field(default_factory=list)

    def can_send(self) -> bool:
        return True

    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        self.sent.append((data, addr))


class _Fleet:
    """Five vehicles in exact formation, each from its own address, through one FleetLink."""

    def __init__(self, key: bytes | None) -> None:
        self.wall = WALL0
        self.link = FleetLink(SYSIDS, signing_key=key, clock=lambda: self.t, wall_clock=lambda: self.wall)
        self.ep = _Endpoint()
        self.link._main = self.ep  # type: ignore[assignment]
        self.enc = {s: Encoder(make_codec(s, 1, signing_key=key)) for s in SYSIDS}
        self.addr = {s: ("127.0.0.1", 20000 + s) for s in SYSIDS}
        self.t = 0.0
        self.parser = DatagramParser(make_codec(255, 190))
        self.loop = FormationLoop(SYSIDS, offsets_ne_m=OFFSETS, topology=topo.preset("full", 4),
                                  omega_rad_s=OMEGA, radius_m=R, rate_hz=1 / DT)

    def frame(self, sysid: int, msg: Any) -> bytes:
        enc = self.enc[sysid]
        enc.refresh_timestamp(self.wall)
        return enc.encode(msg)

    def feed(self, sysid: int, msg: Any, addr: tuple[str, int] | None = None) -> None:
        self.link._handle_fleet(self.frame(sysid, msg), addr or self.addr[sysid], self.t)

    def genuine(self) -> None:
        for i, s in enumerate(SYSIDS):
            if round(self.t / DT) % 50 == 0:
                self.feed(s, ml.MAVLink_heartbeat_message(1, 3, 129, GUIDED, 4, 3))
            p, v = _circle(i, self.t)
            self.feed(s, ml.MAVLink_local_position_ned_message(int(self.t * 1000), *p, *v))

    def start(self) -> None:
        self.genuine()
        self.loop.start(self.link.views, self.t)
        self.link.envelope = SetpointEnvelope.for_formation(
            self.loop._centre, R, OFFSETS, margin_m=300.0, speed_max_mps=45.0, accel_max_mps2=15.0)

    def tick(self) -> dict[int, tuple[float, ...]]:
        """One tick: liveness, the law, the setpoints sent; {sysid: decoded (x, y, vx, vy)} sent."""
        self.link.update_liveness(self.t)
        sps, _ = self.loop.tick(self.t, self.t, self.link.views)
        n0 = len(self.ep.sent)
        out: dict[int, tuple[float, ...]] = {}
        for sp in sps:
            self.link.send_setpoint(sp.sysid, int(self.t * 1000), 0, sp.pos_ned_m, sp.vel_ned_mps,
                                    sp.acc_ned_mps2, sp.yaw_rad)
        for data, _ in self.ep.sent[n0:]:
            for m in self.parser.parse(data):
                out[m.target_system] = (m.x, m.y, m.vx, m.vy)
        return out

    def advance(self) -> None:
        self.t = round(self.t + DT, 6)
        self.wall += DT


def _fuzz_messages(t_ms: int) -> Iterator[Any]:
    """Every field the ground station reads (and the common ones it ignores) at each extreme value."""
    for x in EXTREMES:
        for k in range(6):
            vals = [10.0, 10.0, -100.0, 31.0, 0.0, 0.0]
            vals[k] = x
            yield ml.MAVLink_local_position_ned_message(t_ms, *vals)
        yield ml.MAVLink_named_value_float_message(t_ms, b"THRUST", x)
        yield ml.MAVLink_param_value_message(b"SIM_LINK_CUT_S", x, ml.MAV_PARAM_TYPE_REAL32, 100, 1)
        yield ml.MAVLink_attitude_message(t_ms, x, x, x, x, x, x)
        yield ml.MAVLink_vfr_hud_message(x, x, 0, 50, x, x)
    for tb in (0, 2**32 - 1):
        yield ml.MAVLink_local_position_ned_message(tb, 10.0, 10.0, -100.0, 31.0, 0.0, 0.0)
    for lat in (-(2**31), 2**31 - 1):
        yield ml.MAVLink_global_position_int_message(t_ms, lat, lat, lat, lat, -(2**15), 2**15 - 1, 0, 65535)
    yield ml.MAVLink_sys_status_message(2**32 - 1, 2**32 - 1, 2**32 - 1, 65535, 65535, -1, 127, 65535, 65535,
                                        65535, 65535, 65535, 65535)
    yield ml.MAVLink_heartbeat_message(255, 255, 255, GUIDED, 255, 255)
    for i in range(200):  # names the view keeps per name: a flood of new ones must stay bounded
        yield ml.MAVLink_named_value_float_message(t_ms, f"N{i}".encode(), 1.0)
        yield ml.MAVLink_param_value_message(f"P{i}".encode(), 1.0, ml.MAV_PARAM_TYPE_REAL32, 100, 1)


Sent = dict[int, tuple[float, ...]]


def _fly(fleet: _Fleet, ticks: int, attack: dict[int, list[tuple[int, Any]]]) -> list[Sent]:
    """``attack``: tick -> [(sysid, message)] injected from that vehicle's own address."""
    out = []
    for k in range(ticks):
        fleet.genuine()
        for sysid, msg in attack.get(k, []):
            fleet.feed(sysid, msg)
        out.append(fleet.tick())
        fleet.advance()
    return out


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_extreme_values_from_a_vehicles_own_address_never_reach_the_law_or_a_setpoint(
        key: bytes | None) -> None:
    """Row 1 (x = 3e38 claiming the leader: OverflowError, exit 1), row 2 (x = 1e9: followers sent 16,640 km
    away) and the fuzz of every field: the link, the law and the send path go on; every setpoint is
    finite, within the formation's reach and the airspeed limit, and within 0.5 m of the same flight
    without the attack."""
    ref, hit = _Fleet(key), _Fleet(key)
    ref.start()
    hit.start()
    attack: dict[int, list[tuple[int, Any]]] = {}
    k = 20
    for msg in _fuzz_messages(400):
        for sysid in (1, 3):  # the leader and a follower
            attack.setdefault(k, []).append((sysid, msg))
        k += 1
    attack.setdefault(k + 5, []).append((1, ml.MAVLink_local_position_ned_message(
        int((k + 5) * DT * 1000), 1e9, 0.0, -100.0, 31.0, 0.0, 0.0)))
    ticks = k + 60
    a = _fly(ref, ticks, {})
    b = _fly(hit, ticks, attack)
    centre = hit.loop._centre
    reach = R + math.hypot(*OFFSETS[-1]) + 300.0
    worst = 0.0
    for sa, sb in zip(a, b, strict=True):
        for s, (x, y, vx, vy) in sb.items():
            assert all(math.isfinite(v) for v in (x, y, vx, vy))
            assert math.hypot(x - centre[0], y - centre[1]) <= reach + 1e-3
            assert math.hypot(vx, vy) <= 45.0 + 1e-3
            if s in sa:
                worst = max(worst, math.hypot(x - sa[s][0], y - sa[s][1]))
    assert worst < 0.5, worst
    for v in hit.link.views.values():
        assert v.sample is not None and all(math.isfinite(c) and abs(c) < 1e6 for c in v.sample.pos_ned_m)
        assert len(v.actuators) <= 64 and len(v.params) <= 1024
    g = hit.link.views[1].gate
    assert g.rejected >= 6 * len(EXTREMES) and hit.link.counters.rx_implausible == (
        hit.link.views[1].gate.rejected + hit.link.views[3].gate.rejected)


def test_the_send_path_without_an_envelope_drops_a_setpoint_float32_cannot_carry() -> None:
    fleet = _Fleet(None)
    fleet.genuine()
    assert not fleet.link.send_setpoint(2, 0, 0, (1e39, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    assert not fleet.link.send_setpoint(2, 0, 0, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    assert fleet.link.counters.tx_setpoints_dropped == 2 and fleet.ep.sent == []
    with pytest.raises((OverflowError, struct.error)):  # what the packer would do with it
        struct.pack("<f", 1e39)


def test_a_24_ms_burst_of_a_wrong_follower_position_never_reaches_the_law() -> None:
    """Row 3: two samples 40 m off (24 ms at 50 Hz) from follower 3's own address."""
    ref, hit = _Fleet(None), _Fleet(None)
    ref.start()
    hit.start()
    attack = {}
    for k in (30, 31):
        p, v = _circle(2, k * DT)
        wrong = ml.MAVLink_local_position_ned_message(int(k * DT * 1000), p[0] + 40.0, p[1], p[2], *v)
        attack[k] = [(3, wrong)]
    _fly(ref, 60, {})
    _fly(hit, 60, attack)
    assert hit.link.views[3].gate.rejected == 2
    assert ref.loop.last is not None and hit.loop.last is not None
    assert float(abs(ref.loop.last.error - hit.loop.last.error).max()) < 1e-6


def test_a_second_address_claiming_a_sysid_is_dropped_counted_and_reported_rate_limited() -> None:
    """Row 4/5: 100 Hz spoofed HEARTBEATs (LOITER) and positions claiming sysid 3 from another port:
    they never change its mode, liveness or address; one duplicate_sysid event per period."""
    fleet = _Fleet(None)
    events: list[tuple[str, int | None, dict[str, Any]]] = []
    fleet.link.on_event = lambda kind, reason, sysid, detail: events.append((kind, sysid, detail))
    fleet.start()
    spoof = ("127.0.0.1", 40404)
    for _ in range(600):  # 12 s
        fleet.genuine()
        fleet.feed(3, ml.MAVLink_heartbeat_message(1, 3, 129, 12, 4, 3), spoof)  # LOITER
        fleet.feed(3, ml.MAVLink_local_position_ned_message(int(fleet.t * 1000), 5e3, 5e3, -100.0, 0, 0, 0),
                   spoof)
        fleet.tick()
        fleet.advance()
    v = fleet.link.views[3]
    assert v.mode == GUIDED and v.addr == fleet.addr[3]
    assert all(addr != spoof for _, addr in fleet.ep.sent)
    assert fleet.link.counters.rx_duplicate_sysid == 1200
    dups = [e for e in events if e[0] == "duplicate_sysid"]
    assert len(dups) == 2 and dups[0][1] == 3 and dups[1][2]["frames"] > 100  # at 0 s and 10 s


def test_spoofed_heartbeats_do_not_hide_a_real_cut_nor_take_the_address() -> None:
    fleet = _Fleet(None)
    fleet.start()
    spoof = ("127.0.0.1", 40404)
    lost_at = None
    for k in range(500):
        t_cut = k >= 100  # vehicle 3 silent from 2 s on (a 6 s cut)
        for i, s in enumerate(SYSIDS):
            if s == 3 and t_cut:
                continue
            p, vel = _circle(i, fleet.t)
            fleet.feed(s, ml.MAVLink_local_position_ned_message(int(fleet.t * 1000), *p, *vel))
        for _ in range(2):  # 100 Hz heartbeats
            fleet.feed(3, ml.MAVLink_heartbeat_message(1, 3, 129, GUIDED, 4, 3), spoof)
        if 3 in fleet.link.update_liveness(fleet.t) and lost_at is None:
            lost_at = fleet.t
        fleet.advance()
    assert lost_at is not None and 2.0 < lost_at <= 2.0 + 0.25 + 2 * DT
    assert fleet.link.views[3].addr == fleet.addr[3] and fleet.link.views[3].pin.moves == 0


# ------------------------------------------------------------------------------- receive path
def test_the_receive_path_keeps_every_vehicle_datagram_under_a_flood_and_sheds_the_rest() -> None:
    """Row: 50k garbage datagrams/s (6-13 false link losses: the kernel dropped vehicles' datagrams
    with the flood). Sorting by source: a pinned vehicle's datagrams are never shed; noise is rejected
    before the parser; the other sources share a bounded queue with a per-source cap."""
    from gcs.links.fleet_link import LinkCounters
    from gcs.links.rx import ShedReceiver

    ctr = LinkCounters()
    rx = ShedReceiver(ctr, other_max=1000, per_source_max=100)
    veh = ("127.0.0.1", 14001)
    rx.trusted = {veh}
    frame = Encoder(make_codec(1, 1)).encode(ml.MAVLink_heartbeat_message(1, 3, 129, 15, 4, 3))
    forged = Encoder(make_codec(3, 1)).encode(ml.MAVLink_heartbeat_message(1, 3, 129, 12, 4, 3))
    for k in range(100_000):
        rx.datagram_received(b"\x00garbage" if k % 2 else b"\xfd\x09junk", ("127.0.0.1", 30000))
        rx.datagram_received(forged, ("127.0.0.1", 31000 + k % 50))
        if k % 1000 == 0:
            rx.datagram_received(frame, veh)
    assert len(rx.vehicle) == 100  # all of them
    assert len(rx.other) == 1000 and ctr.rx_invalid_datagrams == 100_000
    assert ctr.rx_shed == 100_000 - 1000
    assert max(rx._per_source.values()) <= 100
    rx.pop_other()
    assert sum(rx._per_source.values()) == len(rx.other)


def test_gate_a_ground_station_stall_is_no_reason_to_reject() -> None:
    """Under load the ground station may drain a second of queued samples at once: they arrive late
    (rx interval >> vehicle interval), which is delay, not implausibility."""
    g = TelemetryGate(GateLimits())
    _stream(g, 0.0, 1.0)
    rx = 2.0  # a 1 s stall: the samples taken in 1.0..2.0 are all processed at 2.0
    t = 1.0
    while t < 2.0 - 1e-9:
        assert g.check((31.4 * t, 0.0, -100.0), (31.4, 0.0, 0.0), t, rx).accepted, t
        t = round(t + DT, 6)
    assert g.rejected == 0


def test_a_stalled_loop_takes_the_vehicles_waiting_datagrams_before_a_liveness_verdict() -> None:
    """Under load the event loop stalls; when it wakes, the tick's timer may run before the receive
    task, with the vehicles' datagrams already read. update_liveness takes them first: no false loss."""
    from gcs.links.rx import ShedReceiver

    t = [0.0]
    link = FleetLink([1], clock=lambda: t[0])
    rx = link._rx = ShedReceiver(link.counters)
    enc = Encoder(make_codec(1, 1))
    veh = ("127.0.0.1", 14001)
    for k in range(11):  # 0.2 s at 50 Hz: the link is up
        link._handle_fleet(enc.encode(ml.MAVLink_heartbeat_message(1, 3, 129, 15, 4, 3)), veh, 0.02 * k)
        link.update_liveness(0.02 * k)
    assert link.views[1].liveness.up
    for k in range(11, 31):  # the next 0.4 s, all of it read at once after a stall
        pos = ml.MAVLink_local_position_ned_message(20 * k, 0, 0, 0, 30, 0, 0)
        rx.datagram_received(enc.encode(pos), veh)
    t[0] = 0.6
    assert link.update_liveness(0.6) == []
    assert link.views[1].liveness.up and not rx.vehicle


def test_gate_an_old_sample_arriving_late_does_not_make_the_next_one_look_early() -> None:
    """A sample delayed 0.7 s (a stalled sender's queue) and then the current one, on time: the
    vehicle's interval between them (0.7 s) exceeds ours (0 s), which is delay of the first, not a
    clock running ahead; the least-delayed sample is the reference."""
    g = TelemetryGate(GateLimits())
    _stream(g, 0.0, 1.0)
    assert g.check((31.4 * 1.0, 0.0, -100.0), (31.4, 0.0, 0.0), 1.0, 1.7).accepted  # 0.7 s late
    assert g.check((31.4 * 1.7, 0.0, -100.0), (31.4, 0.0, 0.0), 1.7, 1.7).accepted  # on time
    assert all(_stream(g, 1.72, 2.5)) and g.rejected == 0


@pytest.mark.parametrize("module", ["gate", "pinning", "envelope", "throttle"])
def test_the_gate_pinning_envelope_and_throttle_are_pure(module: str) -> None:
    import ast
    from pathlib import Path

    src = Path(__file__).resolve().parent.parent / "gcs" / "links" / f"{module}.py"
    names: set[str] = set()
    for node in ast.walk(ast.parse(src.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    assert not names & {"asyncio", "socket", "zenoh", "pymavlink", "protocol.link", "time"}, names
