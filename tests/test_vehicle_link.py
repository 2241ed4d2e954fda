"""VehicleLink's tables without sockets: the command table, the parameter-list queue, the stream schedule."""

from __future__ import annotations

import math

import pytest

from protocol import mavlink as mav
from protocol.link import Channel, DatagramParser, Encoder
from protocol.mavlink import mavlink2 as ml
from vehicle_sim.endpoint import commands
from vehicle_sim.endpoint.link import VehicleLink
from vehicle_sim.endpoint.param_protocol import ParamListQueue
from vehicle_sim.endpoint.schedule import StreamSchedule
from vehicle_sim.model.vehicle import SimVehicle

GCS = ("127.0.0.1", 14550)
OTHER = ("127.0.0.1", 14551)


class _Wire:
    """A VehicleLink with a GCS codec on the other end of its injected send()."""

    def __init__(self, sysid: int = 1) -> None:
        self.sent: list[tuple[bytes, tuple[str, int]]] = []
        self.link = VehicleLink(SimVehicle(sysid), home=mav.DEFAULT_HOME, stream_rates_hz={},
                                send=lambda b, a: self.sent.append((b, a)))
        self.gcs = Encoder(mav.make_codec(255, 190))
        self.parser = DatagramParser(mav.make_codec(255, 190))

    def send(self, msg: ml.MAVLink_message, addr: tuple[str, int] = GCS, t: float = 0.1) -> list:
        self.sent.clear()
        self.link.handle_datagram(self.gcs.encode(msg), addr, t)
        return [m for b, _ in self.sent for m in self.parser.parse(b)]


def test_every_command_of_the_table_is_acknowledged_and_unknown_ones_are_unsupported() -> None:
    w = _Wire()
    for command in commands.COMMANDS:
        replies = w.send(ml.MAVLink_command_long_message(1, 1, command, 0, 0, 0, 0, 0, 0, 0, 0))
        assert replies and replies[0].get_type() == "COMMAND_ACK" and replies[0].command == command, command
        assert (replies[0].target_system, replies[0].target_component) == (255, 190)
    for unknown in (ml.MAV_CMD_DO_FLIGHTTERMINATION, 31999):
        (ack,) = w.send(ml.MAVLink_command_long_message(1, 1, unknown, 0, 0, 0, 0, 0, 0, 0, 0))
        assert ack.command == unknown and ack.result == ml.MAV_RESULT_UNSUPPORTED
    assert w.link.stats.commands == len(commands.COMMANDS) + 2
    # follow-ups come after the ACK
    replies = w.send(ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0,
                                                     1, 0, 0, 0, 0, 0, 0))
    assert [m.get_type() for m in replies] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]


def test_param_list_queue_restarts_a_requester_and_keeps_the_order_of_others() -> None:
    q = ParamListQueue()
    q.request(GCS, 3)
    q.request(OTHER, 2)
    assert q.pop(2) == [(GCS, 0), (GCS, 1)]
    q.request(GCS, 3)  # GCS asks again: its rest is dropped, the new list queues behind OTHER's
    assert q.pop(10) == [(OTHER, 0), (OTHER, 1), (GCS, 0), (GCS, 1), (GCS, 2)]
    assert len(q) == 0 and q.pop(5) == []


def test_param_list_is_paced_by_param_burst_per_step() -> None:
    w = _Wire()
    w.link.param_burst = 4
    assert w.send(ml.MAVLink_param_request_list_message(1, 1)) == []
    n = w.link.vehicle.params.count
    got = []
    for k in range(1, n):
        w.sent.clear()
        w.link.send_telemetry(0.1 + 0.01 * k)
        got.append(len(w.sent))
        if len(w.link.param_queue) == 0:
            break
    assert got[:-1] == [4] * (len(got) - 1) and sum(got) == n


def test_stream_schedule_intervals_phase_and_off() -> None:
    lpn = ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    hb = ml.MAVLINK_MSG_ID_HEARTBEAT
    s = StreamSchedule({lpn: 50.0, hb: 1.0}, physics_dt_s=0.01, sysid=4)
    ch = Channel(GCS, True, 0.0)
    assert s.phase(0.02) == 0.01 and s.phase(1.0) == 0.03 and s.phase(math.inf) == 0.0
    due_at: dict[int, list[int]] = {}
    for k in range(1, 101):
        for mid, addrs in s.collect(k * 0.01, [ch]):
            assert addrs == [GCS]
            due_at.setdefault(mid, []).append(k)
    assert due_at[hb] == [1, 98]  # at once, then on the vehicle's phase (3 steps early)
    assert len(due_at[lpn]) == 50 and all(k % 2 == 0 for k in due_at[lpn])  # 50 Hz, phase 1 step
    s.set_interval(ch, lpn, math.inf, 1.0)  # off
    assert s.interval(ch, lpn) == math.inf
    assert all(mid != lpn for k in range(101, 131) for mid, _ in s.collect(k * 0.01, [ch]))
    s.set_interval(ch, lpn, None, 1.3)  # back to the default
    assert s.interval(ch, lpn) == 0.02
    s.set_group_rate(ch, [lpn, hb], 0, 1.4)  # REQUEST_DATA_STREAM stop
    assert s.interval(ch, hb) == math.inf
    assert [d for k in range(141, 400) for d in s.collect(k * 0.01, [ch])] == []
    other = Channel(OTHER, False, 1.4)  # another channel still gets the defaults
    got = [(mid, addrs) for t in (4.01, 4.02) for mid, addrs in s.collect(t, [ch, other])]
    assert got == [(hb, [OTHER]), (lpn, [OTHER])]


def test_skipped_fleet_steps_are_flown_so_the_clock_and_the_position_stay_one_trajectory() -> None:
    """After the fleet's scheduler skipped steps (a stalled process) the aircraft flew on: one step
    integrates the skipped span, so the vehicle's time_boot and its position agree (a ground station
    that checks telemetry for physical consistency saw a position jump here before)."""
    from vehicle_sim.endpoint.link import CATCHUP_MAX_S

    w = _Wire()
    lk = w.link
    for k in range(1, 11):  # 0.1 s of normal steps
        lk.step(k * lk.dt)
    st0, t0 = lk.vehicle.state, lk.vehicle.t_s
    lk.step(t0 + 0.6)  # the scheduler skipped 59 steps
    st1 = lk.vehicle.state
    moved = math.hypot(st1.north_m - st0.north_m, st1.east_m - st0.east_m)
    assert moved == pytest.approx(st0.speed_mps * 0.6, rel=0.05), moved  # ~18.6 m, not one period's 0.3 m
    assert lk.vehicle.t_s == pytest.approx(t0 + 0.6)
    before = lk.vehicle.state
    lk.step(lk.vehicle.t_s + 100.0)  # a stall past the bound: at most CATCHUP_MAX_S of it is flown
    moved = math.hypot(lk.vehicle.state.north_m - before.north_m, lk.vehicle.state.east_m - before.east_m)
    assert moved <= before.speed_mps * 1.2 * CATCHUP_MAX_S
