"""Regression tests of the link-layer attacks of issue 10 (D1, D3, D4, D12) and issue 9's merged-port
duplicates: each a bounded loopback attack (or a socketless VehicleLink, which sends nothing), each
failing on the code before its fix (see /work/wt/notes/harden.md)."""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import pytest

from protocol import mavlink as mav
from protocol.link.peers import PROBATION_TIMEOUT_S, PeerTable
from protocol.mavlink import mavlink2 as ml
from tests.attack_helpers import GCS_ADDR, LOOPBACK, HeartbeatPump, Wire, flood_from_new_ports, gcs_heartbeat
from tests.conftest import FleetProcess, control
from vehicle_sim.config import build_config
from vehicle_sim.control_port import REPLY_MAX, control_command
from vehicle_sim.endpoint import streams
from vehicle_sim.endpoint.link import VehicleLink
from vehicle_sim.fleet import Fleet

pytestmark = pytest.mark.timeout(90)

LPN = ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def _addr(i: int) -> tuple[str, int]:
    return (LOOPBACK, 20000 + i)


def _default_rates() -> dict[int, float]:
    return streams.default_rates_hz(build_config({"count": 1, "base_port": 0, "outs": []}).telemetry)


# ------------------------------------------------------------------------------------- D1


def test_d1_param_list_queue_bounded_per_peer() -> None:
    """1,000 list requests from distinct addresses: one pending position per (admitted) peer, the
    entries of evicted peers gone, and the GCS heard before the attack gets its list within 1 s."""
    w = Wire()
    n = w.link.vehicle.params.count
    for k in range(3):  # the legitimate GCS has been talking for 1 s
        w.send(w.frame(gcs_heartbeat()), GCS_ADDR, 0.5 * k)
    req = w.frame(ml.MAVLink_param_request_list_message(1, 1))
    for i in range(1000):
        w.send(req, _addr(i), 1.0 + i * 1e-4)
    q = w.link.param_queue
    assert len(q) <= (w.link.peers.max_peers + 1) * n, len(q)
    w.send(w.frame(ml.MAVLink_param_request_list_message(1, 1)), GCS_ADDR, 1.1)
    w.sent.clear()
    w.run(1.1, 2.1)
    got = {m.param_index for m in w.messages_to(GCS_ADDR) if m.get_type() == "PARAM_VALUE"}
    assert got == set(range(n))
    assert len(q) <= w.link.peers.max_peers * n  # nothing of the 1,000 left behind


def _late(ctl: int) -> tuple[int, int]:
    s = json.loads(control(ctl, "stats"))
    return int(s["steps"]), int(s["late_steps"])


def test_d1_param_list_attack_keeps_physics_on_time_and_the_gcs_list_complete(
        fleet_process_factory: Any, client_factory: Any) -> None:
    fp: FleetProcess = fleet_process_factory("--count", "1", "--base-port", "0", "--no-out",
                                             "--control-port", "0")
    assert fp.control_port is not None
    port = fp.ports[1]
    gcs = client_factory(port)
    with HeartbeatPump(gcs, period_s=0.5):
        gcs.wait_for("HEARTBEAT", timeout=5)
        deadline = time.monotonic() + 5
        while len(gcs.messages("HEARTBEAT")) < 3:  # ~1.5 s of 2 Hz GCS heartbeats: a known peer
            assert time.monotonic() < deadline
            time.sleep(0.05)
        steps0, late0 = _late(fp.control_port)
        req = gcs.encoder.encode(ml.MAVLink_param_request_list_message(1, 1))
        flood = threading.Thread(target=flood_from_new_ports, args=((LOOPBACK, port), req, 1000, 500.0))
        flood.start()
        time.sleep(0.3)  # the attack (2 s at 500 requests/s) is under way when the GCS asks
        t0 = time.monotonic()
        gcs.send(ml.MAVLink_param_request_list_message(1, 1))
        n = 22
        deadline = t0 + 3.0
        while True:
            got = {m.param_index for _, m in gcs.messages("PARAM_VALUE", since=t0)}
            if got and len(got) == next(m for _, m in gcs.messages("PARAM_VALUE", since=t0)).param_count:
                break
            assert time.monotonic() < deadline, f"GCS got {len(got)} of {n} parameters in 3 s"
            time.sleep(0.01)
        t_list = time.monotonic() - t0
        flood.join(30)
        steps1, late1 = _late(fp.control_port)
    late, steps = late1 - late0, steps1 - steps0
    print(f"D1: list in {t_list:.3f} s during 1,000 requests; late {late} of {steps} steps")
    assert t_list < 2.0
    # Before the fix 60 % of the steps were late; a loaded 2-core machine alone makes up to ~12 % late.
    assert steps >= 150 and late <= 5 + 0.25 * steps, (late, steps)


# ------------------------------------------------------------------------------------- D3


def test_d3_flood_of_new_ports_does_not_evict_a_known_gcs() -> None:
    w = Wire(outs=[(LOOPBACK, 14551)])
    for k in range(3):  # the GCS has been heard for 1 s, and asked for 10 Hz positions
        w.send(w.frame(gcs_heartbeat()), GCS_ADDR, 0.5 * k)
    w.send(w.frame(ml.MAVLink_request_data_stream_message(1, 1, ml.MAV_DATA_STREAM_POSITION, 10, 1)),
           GCS_ADDR, 1.0)
    gcs_ch = w.link.peers.get(GCS_ADDR)
    assert gcs_ch is not None and gcs_ch.overrides
    hb = w.frame(gcs_heartbeat())
    admitted = 0
    for i in range(1500):  # 500 new ports per second for 3 s, the GCS beating at 1 Hz
        t = 1.0 + i / 500
        if i % 500 == 0:
            w.send(w.frame(gcs_heartbeat()), GCS_ADDR, t)
        before = len(w.link.peers)
        w.send(hb, _addr(i), t)
        admitted += len(w.link.peers) > before or _addr(i) in w.link.peers
        assert w.link.peers.get(GCS_ADDR) is gcs_ch, f"GCS evicted by newcomer {i}"
        assert (LOOPBACK, 14551) in w.link.peers
    assert gcs_ch.overrides  # its stream rates survived
    print(f"D3: {admitted} of 1500 newcomers admitted in 3 s")
    assert admitted <= 3 * 10 + 16


def test_d3_refused_newcomers_cost_no_parsing() -> None:
    """Beyond the newcomer rate a datagram from a new port is dropped before parsing (the costly step)."""
    w = Wire()

    class Counting:
        def __init__(self, inner: Any) -> None:
            self.inner, self.calls = inner, 0

        def parse(self, data: bytes) -> Any:
            self.calls += 1
            return self.inner.parse(data)

        def __getattr__(self, name: str) -> Any:
            return getattr(self.inner, name)

    counting = Counting(w.link.parser)
    w.link.parser = counting  # type: ignore[assignment]
    hb = w.frame(gcs_heartbeat())
    for i in range(1000):  # 1,000 new ports within 0.1 s
        w.send(hb, _addr(i), i * 1e-4)
    assert w.link.stats.rx_peer_refused >= 1000 - 16 - 2
    assert counting.calls <= 16 + 2, counting.calls


def test_d3_peer_policy_signed_newcomers_and_probation() -> None:
    """A full table of known peers refuses unsigned newcomers but admits a signed one (in place of an
    unsigned peer); a guarded stranger is forgotten after the short probation timeout."""
    table = PeerTable(max_peers=2, new_peer_rate_hz=1.0, new_peer_burst=2, guard="all")
    a, _ = table.admit(_addr(1), 0.0)
    b, _ = table.admit(_addr(2), 0.0)
    assert a is not None and b is not None and a.limited
    assert table.admit(_addr(3), 0.1) == (None, None)  # out of tokens
    for ch in (a, b):
        table.heard(ch, 1.0)
    assert a.known and b.known and not a.limited
    assert table.admit(_addr(4), 3.0) == (None, None)  # tokens again, but every slot is protected
    c, evicted = table.admit(_addr(5), 3.0, signed=True)
    assert c is not None and c.known and evicted in (a, b)
    d, evicted = table.admit(_addr(6), 9.0)  # the remaining unsigned peer went silent: not protected
    assert d is not None and evicted is not None and not evicted.signed
    assert [ch.addr for ch in table.expire(9.0 + PROBATION_TIMEOUT_S + 0.1)] == [_addr(6)]
    assert table.refused == 2


# ------------------------------------------------------------------------------------- D4


def test_d4_unknown_peer_gets_a_bounded_reply() -> None:
    """One HEARTBEAT or one REQUEST_DATA_STREAM from a peer that never speaks again brings back no
    more than 10x its bytes over 30 s; a peer that keeps talking gets the full telemetry."""
    w = Wire(rates=_default_rates(), amplification_guard="all")
    a, b, gcs = _addr(1), _addr(2), GCS_ADDR
    hb = w.frame(gcs_heartbeat())
    rds = w.frame(ml.MAVLink_request_data_stream_message(1, 1, ml.MAV_DATA_STREAM_ALL, 50, 1))
    w.send(hb, a, 0.0)
    w.send(rds, b, 0.0)
    t = 0.0
    for k in range(30):
        w.send(w.frame(gcs_heartbeat()), gcs, float(k))
        t = w.run(t, k + 1.0)
    amp_a, amp_b = w.bytes_to(a) / len(hb), w.bytes_to(b) / len(rds)
    lpn = [m for m in w.messages_to(gcs) if m.get_type() == "LOCAL_POSITION_NED"]
    print(f"D4: amplification heartbeat {amp_a:.1f}x, request_data_stream {amp_b:.1f}x; "
          f"the talking GCS got {len(lpn)} positions in 30 s")
    assert amp_a <= 10 and amp_b <= 10
    assert len(lpn) >= 0.9 * 50 * 28


# ------------------------------------------------------------------------------------ D12


def _socketless_fleet(count: int) -> Fleet:
    cfg = build_config({"count": count, "base_port": 0, "outs": []})
    fleet = Fleet(cfg)
    for v in fleet.vehicles:
        lk = VehicleLink(v, home=mav.DEFAULT_HOME, stream_rates_hz={}, send=lambda b, a: None)
        fleet.links.append(lk)
        fleet.ports.append(0)
    return fleet


def test_d12_control_port_stats_fit_a_datagram_and_unknown_vehicles_are_errors() -> None:
    fleet = _socketless_fleet(120)
    first = control_command(fleet, "stats")
    assert len(first.encode()) <= REPLY_MAX
    page = json.loads(first)
    seen = set(page["vehicles"])
    for k in range(2, int(page["pages"]) + 1):
        reply = control_command(fleet, f"stats {k}")
        assert len(reply.encode()) <= REPLY_MAX
        seen |= set(json.loads(reply)["vehicles"])
    assert seen == {str(s) for s in range(1, 121)}
    for bad in ("restore 121", "cut 121", "get 121 SIM_LINK_CUT", "set 121 SIM_LINK_CUT 0", "stats 99",
                "restore x"):
        assert control_command(fleet, bad).startswith("error "), bad
    assert control_command(fleet, "restore 3") == "ok"  # a known vehicle that is not cut


# ------------------------------------------------------------------- issue 9: merged port


def test_merged_port_udpin_command_is_acknowledged_once(fleet_process_factory: Any) -> None:
    """pymavlink's udpin sends each frame to every vehicle address it heard: one command, one ACK."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:0", source_system=255, source_component=190)
    try:
        merged = conn.port.getsockname()[1]
        fp: FleetProcess = fleet_process_factory("--count", "3", "--base-port", "0",
                                                 "--out", f"{LOOPBACK}:{merged}")
        deadline = time.monotonic() + 10
        while len(conn.clients) < 3 or not conn.mavlink20():
            assert time.monotonic() < deadline, conn.clients
            conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        assert len(conn.clients) == 3 and fp.proc.poll() is None
        conn.mav.command_long_send(2, 1, ml.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 18.0, -1, 0, 0, 0, 0)
        conn.mav.param_request_read_send(3, 1, b"GUID_TIMEOUT", -1)
        acks: list[Any] = []
        values: list[Any] = []
        end = time.monotonic() + 1.5  # a fixed window: duplicates would arrive within it
        while time.monotonic() < end:
            m = conn.recv_match(type=["COMMAND_ACK", "PARAM_VALUE"], blocking=True, timeout=0.1)
            if m is None:
                continue
            if m.get_type() == "COMMAND_ACK" and m.command == ml.MAV_CMD_DO_CHANGE_SPEED:
                acks.append(m)
            elif m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_TIMEOUT":
                values.append(m)
        print(f"merged port: {len(acks)} COMMAND_ACK, {len(values)} PARAM_VALUE")
        assert [a.get_srcSystem() for a in acks] == [2]
        assert [v.get_srcSystem() for v in values] == [3]
    finally:
        conn.close()
