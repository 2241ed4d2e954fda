"""gcs.bus: publishing to a third-party subscriber in another process, and the command queryable.

Every bus listens on its own free loopback port; the subscriber is tests/zenoh_probe.py (plain
eclipse-zenoh + protocol.messages, no gcs); commands come from gcs.bus.client.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from gcs.bus import Bus, ConfigUnavailable, client_session, fetch_config, send_command
from gcs.eventlog import EventLog, read_events
from protocol import keys
from protocol import messages as m
from tests.bus_support import LoopThread, Probe, endpoint, free_port, wait_until

FID = "t-bus"


def state(sysid: int, t: float = 0.0) -> m.StateMsg:
    return m.StateMsg(formation_id=FID, sysid=sysid, role="leader" if sysid == 1 else "follower", t_s=t,
                      unix_time_s=time.time(), mode="GUIDED", armed=True, status="ACTIVE", link_up=True,
                      link_age_s=0.05, pos_ned_m=(1.0, 2.0, -100.0), vel_ned_mps=(10.0, 0.0, 0.0),
                      slot_ned_m=(1.0, 2.5), error_m=(0.0, -0.5))


def event(i: int, kind: str = "link_lost") -> m.EventMsg:
    return m.EventMsg(t_s=float(i), unix_time_s=time.time(), kind=kind, reason=f"event {i}", sysid=4,
                      epoch=max(i, 0),
                      before=m.TopologySnapshot(name="line", edges=[(2, 3), (3, 4)], pinned=[2]),
                      after=m.TopologySnapshot(name="line", edges=[(2, 3)], pinned=[2], lost=[4]),
                      eigenvalues=[0.38, 2.62], covered=True, interval=(0.1, 5.5), ace=2.5,
                      actions=[{"type": "reset", "sysid": 3}])


ACE = m.AceMsg(t_s=1.0, window_s=10.0, ace=1.5, threshold=50.0, entries={1: (0.0, 0.0), 2: (1.0, 2.0)})
TOPOLOGY = m.TopologyMsg(t_s=1.0, epoch=1, name="line", n_followers=2, follower_sysids=[2, 3],
                         edges=[(2, 3)], pinned=[2], eigenvalues=[0.38, 2.62], certified_interval=(0.1, 5.5),
                         covered=True, gamma=0.7)
LINK = m.LinkMsg(sysid=3, up=True, age_s=0.02, rate_hz=50.0, loss_fraction=0.0, address="127.0.0.1:14553")


@pytest.fixture
def loop() -> Iterator[LoopThread]:
    with LoopThread() as lt:
        yield lt


def _ok(cmd: m.Command) -> m.CommandReply:
    return m.CommandReply.success(cmd.cmd)


def test_every_payload_reaches_a_subscriber_in_another_process(loop: LoopThread, tmp_path: Path) -> None:
    ep = endpoint(free_port())
    log = EventLog(tmp_path / "events.jsonl")
    bus = Bus(FID, listen=[ep], event_log=log)
    try:
        bus.start(loop.loop, _ok)
        wait_until(lambda: bus.status().connected, 10, "the bus session")
        probe = Probe(ep, keys.everything(FID)).wait_ready()
        try:
            def warm() -> object:  # until the probe's subscription has reached the bus
                loop.call(lambda: bus.publish_state(state(2)))
                return probe.samples(m.STATE_SCHEMA)
            wait_until(warm, 15, "a first state at the probe", step=0.05)
            st3, ev0 = state(3, 1.0), event(0)
            sent: list[m.Payload] = [st3, ACE, TOPOLOGY, LINK, ev0]
            loop.call(lambda: (bus.publish_state(st3), bus.publish_ace(ACE),
                               bus.publish_topology(TOPOLOGY), bus.publish_link(LINK),
                               bus.publish_event(ev0)))
            expect = {keys.state(FID, 3): sent[0], keys.ace(FID): ACE, keys.topology(FID): TOPOLOGY,
                      keys.link(FID, 3): LINK, keys.event(FID): sent[4]}

            def arrived() -> bool:
                got = {s["key"] for s in probe.samples()}
                return set(expect) <= got
            wait_until(arrived, 10, "every payload at the probe")
            for s in probe.samples():
                assert s["error"] is None, s
                if s["key"] in expect and s["key"] != keys.state(FID, 2):
                    msg = expect[s["key"]]
                    if s["key"] == keys.state(FID, 3):
                        assert s["payload"]["sysid"] == 3
                    assert s["schema"] == msg.SCHEMA
            by_key = {s["key"]: s for s in probe.samples()}
            for key, msg in expect.items():
                assert type(msg).model_validate(by_key[key]["payload"]) == msg, key
        finally:
            end = probe.stop()
        assert end["gcs_loaded"] is False  # the third party decoded everything without gcs
    finally:
        bus.close()
        log.close()
    assert [e.t_s for e in read_events(log.path)] == [0.0]


def test_a_burst_of_2000_events_arrives_complete(loop: LoopThread, tmp_path: Path) -> None:
    ep = endpoint(free_port())
    log = EventLog(tmp_path / "events.jsonl")
    bus = Bus(FID, listen=[ep], event_log=log, state_queue=256)
    n = 2000
    try:
        bus.start(loop.loop, _ok)
        wait_until(lambda: bus.status().connected, 10, "the bus session")
        probe = Probe(ep, keys.everything(FID)).wait_ready()
        try:
            def warm() -> object:
                loop.call(lambda: bus.publish_event(event(-1, "bus_connected")))
                return probe.samples(m.EVENT_SCHEMA)
            wait_until(warm, 15, "a first event at the probe", step=0.05)
            warm_count = len(probe.samples(m.EVENT_SCHEMA))

            def burst() -> float:
                t0 = time.perf_counter()
                for i in range(n):
                    bus.publish_event(event(i))
                    bus.publish_state(state(2, float(i)))
                return time.perf_counter() - t0
            publish_s = loop.call(burst, timeout=30)
            wait_until(lambda: len(probe.samples(m.EVENT_SCHEMA)) >= warm_count + n, 60,
                       f"{n} events at the probe")
            # the states are allowed to drop; give them a moment to land before counting
            wait_until(lambda: bus.status().queued == 0, 10, "the state queue to drain")
        finally:
            probe.stop()
        events = [s for s in probe.samples(m.EVENT_SCHEMA) if s["payload"]["kind"] == "link_lost"]
        assert sorted(s["payload"]["t_s"] for s in events) == [float(i) for i in range(n)]
        states = len(probe.samples(m.STATE_SCHEMA))
        st = bus.status()
        print(f"burst: {n} events + {n} states published from the loop in {publish_s * 1e3:.1f} ms; "
              f"events received {len(events)}, states received {states}, states dropped {st.dropped}")
        assert st.reliable_dropped == 0 and st.put_errors == 0
        assert publish_s < 5.0, "publishing from the loop must not wait for zenoh"
        # events wait for a congested link (BLOCK), states give way (DROP)
        pubs = bus._publishers
        assert pubs[keys.event(FID)].congestion_control == zenoh.CongestionControl.BLOCK
        assert pubs[keys.state(FID, 2)].congestion_control == zenoh.CongestionControl.DROP
    finally:
        bus.close()
        log.close()
    assert len(read_events(log.path)) >= n + 1


def test_state_queue_drops_oldest_and_counts_while_events_wait(loop: LoopThread, tmp_path: Path) -> None:
    # A session that cannot open (port taken) keeps everything queued: the counters are exact.
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        ep = endpoint(taken.getsockname()[1])
        log = EventLog(tmp_path / "events.jsonl")
        bus = Bus(FID, listen=[ep], event_log=log, state_queue=10, reliable_limit=5, retry_period_s=0.2)
        try:
            bus.start(loop.loop, _ok)
            loop.call(lambda: [bus.publish_state(state(2, float(i))) for i in range(100)])
            loop.call(lambda: [bus.publish_event(event(i)) for i in range(8)])
            st = bus.status()
            assert (st.queued, st.dropped) == (10, 90)
            assert (st.reliable_queued, st.reliable_dropped) == (5, 3)
            assert st.events_logged == 8
            assert [e.t_s for e in bus._reliable] == [3.0, 4.0, 5.0, 6.0, 7.0]  # type: ignore[attr-defined]
            assert [s.t_s for s in bus._lossy] == [float(i) for i in range(90, 100)]  # type: ignore[attr-defined]
        finally:
            bus.close()
            log.close()
    assert len(read_events(log.path)) == 8  # the log has every event, the queue the newest 5


def test_good_commands_run_on_the_service_loop_and_get_its_reply(loop: LoopThread) -> None:
    ep = endpoint(free_port())
    calls: list[tuple[m.Command, int]] = []

    def on_command(cmd: m.Command) -> m.CommandReply:
        calls.append((cmd, threading.get_ident()))
        if isinstance(cmd, m.IsolateCmd) and cmd.sysid == 9:
            return m.CommandReply.failure(cmd.cmd, "sysid: 9 is not a vehicle of this formation")
        return m.CommandReply.success(cmd.cmd, n=len(calls))

    bus = Bus(FID, listen=[ep])
    try:
        bus.start(loop.loop, on_command)
        wait_until(lambda: bus.status().connected, 10, "the bus session")
        reply = send_command(m.IsolateCmd(sysid=4), formation_id=FID, connect=ep, auth=False)
        assert reply.ok and reply.cmd == "isolate" and reply.detail == {"n": 1}
        assert calls[0] == (m.IsolateCmd(sysid=4), loop.thread_id)
        drill = m.DrillCmd(drill=m.LinkLossDrill(sysid=4, at_s=10, duration_s=15))
        assert send_command(drill, formation_id=FID, connect=ep, auth=False).ok
        assert calls[1][0] == drill
        refused = send_command(m.IsolateCmd(sysid=9), formation_id=FID, connect=ep, auth=False)
        assert not refused.ok and "not a vehicle" in (refused.error or "")
        st = bus.status()
        assert (st.commands_ok, st.commands_failed, st.commands_rejected) == (2, 1, 0)
        assert all(tid == loop.thread_id for _, tid in calls)
    finally:
        bus.close()


def _malformed(i: int) -> tuple[str, bytes]:
    """(verb, payload) of the i-th malformed command: every class in turn."""
    good = {"schema": "frftc.cmd/1", "cmd": "isolate", "sysid": 4}
    k = i % 10
    if k == 0:
        return "isolate", bytes([(i * 7 + j) % 256 for j in range(1 + i % 40)])  # garbage bytes
    if k == 1:
        return "isolate", json.dumps(good).encode()[: 5 + i % 20]  # truncated JSON
    if k == 2:
        return "isolate", json.dumps({**good, "schema": f"frftc.cmd/{2 + i % 3}"}).encode()
    if k == 3:
        return "drill", json.dumps({**good, "cmd": "drill", "drill": {"kind": "meteor", "sysid": 4}}).encode()
    if k == 4:
        return "isolate", json.dumps({**good, f"field{i}": 1}).encode()
    if k == 5:
        return "isolate", json.dumps({**good, "sysid": 255 + i}).encode()
    if k == 6:
        return "drill", json.dumps({"schema": "frftc.cmd/1", "cmd": "drill", "drill": {
            "kind": "link_loss", "sysid": 4, "duration_s": 600.5 + i}}).encode()
    if k == 7:
        return "rejoin", json.dumps({**good, "sysid": str(4)}).encode()  # wrong type
    if k == 8:
        return "rejoin", json.dumps(good).encode()  # an isolate sent to the rejoin key
    return "set_topology", json.dumps({"schema": "frftc.cmd/1", "cmd": "set_topology",
                                       "edges": [[2, 2]], "pinned": [2]}).encode()


def test_1000_malformed_commands_are_answered_and_never_reach_the_service(loop: LoopThread) -> None:
    ep = endpoint(free_port())
    calls: list[m.Command] = []
    bus = Bus(FID, listen=[ep])
    try:
        bus.start(loop.loop, lambda c: (calls.append(c), m.CommandReply.success(c.cmd))[1])
        wait_until(lambda: bus.status().connected, 10, "the bus session")
        errors: list[str] = []
        t0 = time.monotonic()
        with client_session(ep) as session:
            for i in range(1000):
                verb, payload = _malformed(i)
                replies = list(session.get(keys.cmd(FID, verb), payload=payload, timeout=5))
                assert len(replies) == 1, f"payload {i}: {len(replies)} replies"
                err = replies[0].err
                assert err is not None, f"payload {i} was accepted: {payload!r}"
                reply = m.CommandReply.from_json(err.payload.to_bytes())
                assert not reply.ok and reply.error
                errors.append(reply.error)
        elapsed = time.monotonic() - t0
        print(f"1000 malformed commands answered in {elapsed:.2f} s")
        assert elapsed < 60
        assert calls == []
        assert bus.status().commands_rejected == 1000
        for i, text in enumerate(errors[:10]):  # one of each class: the message names the field
            assert text.split(":")[0] in {"payload", "schema", "drill", "x", f"field{i}", "sysid", "cmd",
                                          "drill.duration_s"}, (i, text)
        # ...and the service still answers good ones
        assert send_command(m.RejoinCmd(sysid=4), formation_id=FID, connect=ep, auth=False).ok
        assert calls == [m.RejoinCmd(sysid=4)]
    finally:
        bus.close()


def test_a_busy_loop_or_a_failing_handler_gets_an_error_reply(loop: LoopThread) -> None:
    ep = endpoint(free_port())
    calls: list[m.Command] = []

    def on_command(cmd: m.Command) -> m.CommandReply:
        calls.append(cmd)
        if isinstance(cmd, m.IsolateCmd):
            raise RuntimeError("boom")
        if isinstance(cmd, m.RejoinCmd):
            return "ok"  # type: ignore[return-value]
        return m.CommandReply.success(cmd.cmd)

    bus = Bus(FID, listen=[ep], command_timeout_s=0.5)
    try:
        bus.start(loop.loop, on_command)
        wait_until(lambda: bus.status().connected, 10, "the bus session")
        r = send_command(m.IsolateCmd(sysid=4), formation_id=FID, connect=ep, auth=False)
        assert not r.ok and r.error == "internal error: RuntimeError: boom"
        r = send_command(m.RejoinCmd(sysid=4), formation_id=FID, connect=ep, auth=False)
        assert not r.ok and "not a CommandReply" in (r.error or "")
        # A loop that does not take the command in time: reported as not executed, and never run later.
        release = threading.Event()
        loop.loop.call_soon_threadsafe(release.wait, 5.0)
        try:
            r = send_command(m.SetTopologyCmd(preset="full"), formation_id=FID, connect=ep, auth=False)
        finally:
            release.set()
        assert not r.ok and "not executed" in (r.error or ""), r
        loop.call(lambda: None)  # the loop has run past the cancelled hand-off
        assert [c.cmd for c in calls] == ["isolate", "rejoin"]
        assert bus.status().commands_failed == 3
    finally:
        bus.close()


def test_close_interrupts_a_command_waiting_for_the_loop(loop: LoopThread) -> None:
    ep = endpoint(free_port())
    calls: list[m.Command] = []
    bus = Bus(FID, listen=[ep], command_timeout_s=10.0)
    release = threading.Event()
    replies: list[m.CommandReply] = []
    try:
        bus.start(loop.loop, lambda c: (calls.append(c), m.CommandReply.success(c.cmd))[1])
        wait_until(lambda: bus.status().connected, 10, "the bus session")
        loop.loop.call_soon_threadsafe(release.wait, 10.0)  # the service loop is stuck
        sender = threading.Thread(target=lambda: replies.append(
            send_command(m.IsolateCmd(sysid=4), formation_id=FID, connect=ep, timeout_s=8, auth=False)))
        sender.start()
        wait_until(lambda: bus.status().commands_in_flight == 1, 5, "the command to wait for the loop")
        t0 = time.monotonic()
        bus.close()
        close_s = time.monotonic() - t0
        sender.join(10)
    finally:
        release.set()
        bus.close()
    assert close_s < 1.5, f"close() took {close_s:.2f} s with a command in flight"
    assert len(replies) == 1 and not replies[0].ok
    assert replies[0].error == "not executed: the ground station is shutting down"
    loop.call(lambda: None)
    assert calls == []


def test_config_queryable_answers_with_the_current_config(loop: LoopThread) -> None:
    ep = endpoint(free_port())
    bus = Bus(FID, listen=[ep])
    try:
        bus.start(loop.loop, _ok)
        wait_until(lambda: bus.status().connected, 10, "the bus session")
        with pytest.raises(ConfigUnavailable, match="no configuration"):
            fetch_config(formation_id=FID, connect=ep, auth=False)
        cfg = m.ConfigMsg(config={"formation_id": FID, "vehicles": [1, 2, 3]})
        bus.set_config(cfg)
        assert fetch_config(formation_id=FID, connect=ep, auth=False) == cfg
        bus.set_config(m.ConfigMsg(config={"v": 2}))
        assert fetch_config(formation_id=FID, connect=ep, auth=False).config == {"v": 2}
        # a wildcard get on the whole formation sees the config and no command error
        with client_session(ep) as session:
            replies = list(session.get(keys.everything(FID), timeout=3))
        assert [r.ok is not None for r in replies] == [True]
        assert bus.status().config_queries == 4
    finally:
        bus.close()


def test_bus_refuses_remote_endpoints_and_bad_settings() -> None:
    from gcs.bus import BusConfigError

    with pytest.raises(BusConfigError, match="not a loopback address"):
        Bus(FID, connect=["tcp/192.0.2.10:7447"])
    with pytest.raises(BusConfigError, match="not a loopback address"):
        Bus(FID, listen=["tcp/0.0.0.0:7447"])
    with pytest.raises(ValueError, match="formation id"):
        Bus("a/b")
    with pytest.raises(BusConfigError, match="mode"):
        Bus(FID, mode="router")
    bus = Bus(FID, connect=["tcp/192.0.2.10:7447"], allow_remote=True)  # never started: no traffic
    assert bus.settings.connect == ("tcp/192.0.2.10:7447",) and bus.settings.listen == ()
    bus.close()
    bus.close()  # idempotent
