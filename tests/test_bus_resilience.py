"""gcs.bus keeps the service flying when Zenoh is unavailable, and recovers when it returns.

* the listen port is taken: the loop keeps ticking, the bus reports not connected, events land in
  the JSONL log, and the bus opens by itself once the port is free (a Bus built with
  ``require_listen``, as ``gcs serve``'s is, refuses to start instead: tests/test_bus_auth_live.py);
* a `gcs router` killed (SIGKILL) and restarted on the same port: the service-side bus (peer with a
  connect endpoint) keeps publishing into the log meanwhile and publishing resumes through the new
  router;
* shutdown: a service-shaped process with live queryables exits 0 promptly on SIGINT.
"""

from __future__ import annotations

import functools
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from gcs.bus import Bus, send_command
from gcs.eventlog import EventLog, read_events
from protocol import keys
from protocol import messages as m
from tests.bus_support import REPO, LoopThread, Probe, Router, endpoint, env, free_port, wait_until
from tests.test_bus import event, state

FID = "t-res"


def _publish_both(bus: Bus, i: int) -> None:
    """One event and one state, numbered ``i`` (run on the bus's loop thread)."""
    bus.publish_event(event(i))
    bus.publish_state(_state(2, i))


def _ok(cmd: m.Command) -> m.CommandReply:
    return m.CommandReply.success(cmd.cmd)


def _state(sysid: int, t: float) -> m.StateMsg:
    return state(sysid, t).model_copy(update={"formation_id": FID})


def test_listen_port_taken_keeps_the_loop_running_and_logs_events(tmp_path: Path) -> None:
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    ep = endpoint(taken.getsockname()[1])
    log = EventLog(tmp_path / "events.jsonl")
    bus = Bus(FID, listen=[ep], event_log=log, retry_period_s=0.2)
    try:
        with LoopThread() as lt:
            try:
                t0 = time.perf_counter()
                bus.start(lt.loop, _ok)
                start_s = time.perf_counter() - t0
                for i in range(20):
                    lt.call(functools.partial(_publish_both, bus, i))
                wait_until(lambda: bus.status().open_failures >= 3, 10, "three failed opens")
                ticks = lt.ticks
                wait_until(lambda: lt.ticks >= ticks + 25, 5, "the loop to keep ticking")
                st = bus.status()
                assert not st.connected and not st.session_open
                assert "Address already in use" in (st.last_error or ""), st.last_error
                assert st.events_logged == 20 and st.reliable_queued == 20
                assert start_s < 0.5 and lt.max_late_s < 0.5, (start_s, lt.max_late_s)
                assert [e.t_s for e in read_events(log.path)] == [float(i) for i in range(20)]
                # the port comes free: the bus opens by itself and flushes the queued events
                taken.close()
                wait_until(lambda: bus.status().connected, 10, "the bus to open once the port is free")
                wait_until(lambda: bus.status().reliable_queued == 0, 10, "the queued events to go out")
                assert bus.status().published >= 20
            finally:
                bus.close()
    finally:
        taken.close()
        log.close()


def test_router_not_there_yet_the_bus_connects_when_it_comes(tmp_path: Path) -> None:
    port = free_port()
    ep = endpoint(port)
    log = EventLog(tmp_path / "events.jsonl")
    bus = Bus(FID, connect=[ep], event_log=log)
    routers: list[Router] = []
    probe = None
    try:
        with LoopThread() as lt:
            try:
                bus.start(lt.loop, _ok)
                for i in range(10):
                    lt.call(functools.partial(bus.publish_event, event(i)))
                wait_until(lambda: bus.status().session_open, 10, "the peer session (opens without a router)")
                ticks = lt.ticks
                wait_until(lambda: lt.ticks >= ticks + 10, 5, "the loop to keep ticking")
                assert not bus.status().connected
                routers.append(Router(port, "--no-auth"))
                wait_until(lambda: bus.status().connected, 15, "the bus to find the router that came late")
                assert bus.status().reconnects == 0
                probe = Probe(ep, keys.event(FID)).wait_ready()

                def seen() -> bool:
                    lt.call(lambda: bus.publish_event(event(50)))
                    return bool(probe.samples(m.EVENT_SCHEMA)) if probe else False
                wait_until(seen, 15, "an event through the late router", step=0.1)
            finally:
                bus.close()
    finally:
        if probe is not None:
            probe.stop()
        for r in routers:
            r.stop()
        log.close()
    assert [e.t_s for e in read_events(log.path)][:10] == [float(i) for i in range(10)]


def test_router_killed_and_restarted_publishing_resumes(tmp_path: Path) -> None:
    port = free_port()
    ep = endpoint(port)
    router = Router(port, "--no-auth")
    log = EventLog(tmp_path / "events.jsonl")
    bus = Bus(FID, connect=[ep], event_log=log)
    probes: list[Probe] = []
    routers = [router]
    changes: list[tuple[bool, int]] = []  # (connected, thread) as the service loop sees them
    try:
        with LoopThread() as lt:
            try:
                bus.start(lt.loop, _ok, on_connectivity=lambda c: changes.append((c, threading.get_ident())))
                wait_until(lambda: bus.status().connected and bus.status().routers == 1, 15,
                           "the bus to reach the router")
                probes.append(Probe(ep, keys.everything(FID)).wait_ready())

                def seen(probe: Probe, i: int) -> bool:
                    lt.call(lambda: (bus.publish_event(event(i)), bus.publish_state(_state(2, i))))
                    return any(s["payload"]["t_s"] == float(i) for s in probe.samples(m.EVENT_SCHEMA))

                wait_until(lambda: seen(probes[0], 1), 15, "an event through the first router", step=0.1)
                assert probes[0].samples(m.STATE_SCHEMA)

                router.kill()
                probes[0].stop()
                wait_until(lambda: not bus.status().connected, 15, "the bus to notice the router is gone")
                late = lt.max_late_s
                for i in range(100, 150):  # published while there is no router
                    lt.call(functools.partial(_publish_both, bus, i))
                ticks = lt.ticks
                wait_until(lambda: lt.ticks >= ticks + 10, 5, "the loop to keep ticking")
                assert lt.max_late_s < max(0.5, late + 0.25)
                assert not bus.status().connected

                router2 = Router(port, "--no-auth")
                routers.append(router2)
                t0 = time.monotonic()
                wait_until(lambda: bus.status().connected, 15, "the bus to reconnect to the new router")
                reconnect_s = time.monotonic() - t0
                assert bus.status().reconnects == 1
                probes.append(Probe(ep, keys.everything(FID)).wait_ready())
                wait_until(lambda: seen(probes[1], 200), 15, "an event through the restarted router",
                           step=0.1)
                wait_until(lambda: probes[1].samples(m.STATE_SCHEMA), 5, "states through the new router")
                print(f"router restart: bus reconnected {reconnect_s:.2f} s after the new router was ready")
                lt.call(lambda: None)
                assert changes == [(True, lt.thread_id), (False, lt.thread_id), (True, lt.thread_id)]
            finally:
                bus.close()
    finally:
        for p in probes:
            p.stop()
        for r in routers:
            if r.proc.poll() is None:
                r.stop()
        log.close()
    logged = [e.t_s for e in read_events(log.path)]
    assert set(range(100, 150)) <= {int(t) for t in logged}, "events of the outage are in the log"
    assert logged == sorted(logged)


def test_a_process_with_live_queryables_exits_promptly_on_sigint() -> None:
    ep = endpoint(free_port())
    proc = subprocess.Popen([sys.executable, str(REPO / "tests" / "bus_service_process.py"), FID, ep],
                            cwd=REPO, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read() if proc.stderr else ""
        reply = send_command(m.IsolateCmd(sysid=2), formation_id=FID, connect=ep, auth=False)
        assert reply.ok and reply.detail["pid"] == proc.pid  # the queryable is live
        probe = Probe(ep, keys.state_all(FID)).wait_ready()
        try:
            wait_until(lambda: probe.samples(m.STATE_SCHEMA), 10, "state from the process")
        finally:
            probe.stop()
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(10)
        took = time.monotonic() - t0
        out = proc.stdout.read()
        err = proc.stderr.read() if proc.stderr else ""
        assert rc == 0, err
        assert "closed in" in out and "Traceback" not in err
        close_s = float(out.split("closed in ")[1].split()[0])
        assert close_s < 1.5 and took < 3.0, f"close took {close_s:.2f} s, the exit {took:.2f} s"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
