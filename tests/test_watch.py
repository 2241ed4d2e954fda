"""``gcs watch``: the model folds payloads in, the plain and rich renderings show them, and the
subprocess works against the service's peer and a router, and exits 0 on SIGINT / --duration."""

from __future__ import annotations

import io
import signal
import subprocess
import sys
import threading
import time

import pytest

from gcs.bus import Bus, auth
from gcs.watch import WatchModel, render_plain, render_rich
from protocol import keys
from protocol import messages as m
from tests.bus_support import REPO, LoopThread, Router, endpoint, env, free_port, wait_until
from tests.test_messages import EXAMPLES

FID = "frftc"  # the README examples' formation
ROW_4 = ["4", "follower", "GUIDED", "yes", "ACTIVE", "up", "0.04", "0.20", "-0.30", "52"]



@pytest.fixture(autouse=True)
def credentials() -> auth.Credentials:
    """The credentials a service creates on its first start (the session's $XDG_CONFIG_HOME)."""
    return auth.ensure()[0]

def _model() -> WatchModel:
    w = WatchModel(FID, max_events=2)
    w.apply(keys.state(FID, 4), EXAMPLES["state"].encode())
    w.apply(keys.link(FID, 4), EXAMPLES["link"].encode())
    w.apply(keys.ace(FID), EXAMPLES["ace"].encode())
    w.apply(keys.topology(FID), EXAMPLES["topology"].encode())
    for i in range(3):
        w.apply(keys.event(FID), EXAMPLES["event"].replace('"epoch": 2', f'"epoch": {i}').encode())
    return w


def test_model_keeps_the_latest_picture_and_counts_what_it_cannot_read() -> None:
    w = _model()
    assert w.sysids() == [4]
    assert w.vehicle_rows() == [ROW_4]
    assert [e.epoch for e in w.events] == [1, 2]  # the last max_events
    w.apply(keys.state(FID, 5), b"{not json")
    w.apply("formation/other/ace", EXAMPLES["ace"].encode())
    w.apply(keys.ace(FID), EXAMPLES["state"].encode())  # a state where the ACE goes
    assert (w.received, w.undecodable) == (10, 3)
    assert w.last_problem is not None and "schema: expected 'frftc.ace/1'" in w.last_problem
    assert w.ace is not None and w.ace.ace == 1.25  # the bad one did not replace it


def test_plain_and_rich_renderings_show_vehicles_ace_topology_and_events() -> None:
    text = render_plain(_model(), "tcp/127.0.0.1:7447")
    lines = text.splitlines()
    assert lines[0] == "formation frftc via tcp/127.0.0.1:7447: 1 vehicles, 7 samples (0 undecodable)"
    assert lines[1].split() == ["sysid", "role", "mode", "armed", "status", "link", "age_s", "err_x_m",
                                "err_z_m", "rate_hz"]
    assert lines[2].split() == ROW_4
    assert "ACE 1.25 m^2 s (threshold 50, window 10 s)" in text
    assert ("topology line epoch 3: edges 2-3 3-4 4-5; pinned 2; eigenvalues 0.121 1 2.35 3.53 in [0.1, 5.5] "
            "covered, gamma 0.71") in text
    assert "  t=30.2 link_lost sysid 4 epoch 2: no valid message from 4 for 1.5 s (link_timeout 1.5 s)" \
        in text
    from rich.console import Console

    console = Console(file=io.StringIO(), width=160, record=True)
    console.print(render_rich(_model(), "tcp/127.0.0.1:7447"))
    shown = console.export_text()
    for needle in ("GUIDED", "ACE 1.25", "topology line epoch 3", "link_lost sysid 4"):
        assert needle in shown


def _feed(bus: Bus, lt: LoopThread, stop: threading.Event) -> None:
    state = m.StateMsg.from_json(EXAMPLES["state"])
    i = 0
    while not stop.is_set():
        def publish(t_s: float = float(i)) -> None:
            bus.publish_state(state.model_copy(update={"t_s": t_s}))
            bus.publish_ace(m.AceMsg.from_json(EXAMPLES["ace"]))
            bus.publish_topology(m.TopologyMsg.from_json(EXAMPLES["topology"]))
            bus.publish_link(m.LinkMsg.from_json(EXAMPLES["link"]))

        lt.call(publish)
        if i % 10 == 0:
            lt.call(lambda: bus.publish_event(m.EventMsg.from_json(EXAMPLES["event"])))
        i += 1
        stop.wait(0.05)


def _watch(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "gcs.bus_cli", "watch", "--formation", FID, *args],
                            cwd=REPO, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


class _Lines:
    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.text = ""
        self._t = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._t.start()

    def _read(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.text += line


def _run_against(bus: Bus, lt: LoopThread, watch_ep: str, interrupt: bool) -> str:
    stop = threading.Event()
    feeder = threading.Thread(target=_feed, args=(bus, lt, stop), daemon=True)
    proc = _watch("--connect", watch_ep, "--interval", "0.3", *([] if interrupt else ["--duration", "4"]))
    out = _Lines(proc)
    try:
        bus.start(lt.loop, lambda c: m.CommandReply.success(c.cmd))
        feeder.start()
        wait_until(lambda: "GUIDED" in out.text and "topology line epoch 3" in out.text
                   and "link_lost sysid 4" in out.text, 20, "a full snapshot from gcs watch")
        t0 = time.monotonic()
        if interrupt:
            proc.send_signal(signal.SIGINT)
        rc = proc.wait(10)
        took = time.monotonic() - t0
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        bus.close()
    err = proc.stderr.read() if proc.stderr else ""
    assert rc == 0, err
    assert "Traceback" not in err
    if interrupt:
        assert took < 3.0, f"exit took {took:.2f} s"
    out._t.join(5)
    assert out.text.startswith(f"gcs watch: subscribed to formation/{FID}/** via {watch_ep}")
    return out.text


def test_watch_against_the_service_peer_exits_0_on_sigint() -> None:
    ep = endpoint(free_port())
    with LoopThread() as lt:
        text = _run_against(Bus(FID, listen=[ep], credentials=auth.ensure()[0]), lt, ep, interrupt=True)
    assert "ACE 1.25 m^2 s" in text and "---" in text


def test_watch_through_a_router_ends_by_itself_after_duration() -> None:
    port = free_port()
    router = Router(port)
    try:
        with LoopThread() as lt:
            text = _run_against(Bus(FID, connect=[endpoint(port)], credentials=auth.ensure()[0]), lt,
                                endpoint(port), interrupt=False)
        assert "    4  follower" in text or " 4 " in text
    finally:
        router.stop()


def test_watch_without_anything_to_connect_to_exits_1() -> None:
    ep = endpoint(free_port())
    proc = _watch("--connect", ep, "--duration", "1.5")
    try:
        rc = proc.wait(20)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read() if proc.stderr else ""
    assert rc == 1
    assert f"gcs watch: waiting for {ep}" in err and f"could not connect to {ep}" in err
    assert "Traceback" not in err


def test_watch_on_a_terminal_draws_the_rich_table() -> None:
    from gcs.watch import run_watch

    ep = endpoint(free_port())
    buf = io.StringIO()
    stop = threading.Event()
    with LoopThread() as lt:
        bus = Bus(FID, listen=[ep], credentials=auth.ensure()[0])
        feeder = threading.Thread(target=_feed, args=(bus, lt, stop), daemon=True)
        try:
            bus.start(lt.loop, lambda c: m.CommandReply.success(c.cmd))
            wait_until(lambda: bus.status().connected, 10, "the bus session")
            feeder.start()
            assert run_watch(formation_id=FID, connect=ep, duration_s=2.5, out=buf, tty=True,
                             credentials=auth.load()) == 0
        finally:
            stop.set()
            feeder.join(5)
            bus.close()
    text = buf.getvalue()
    assert f"formation {FID} via {ep}" in text
    for needle in ("GUIDED", "ACE 1.25", "topology line epoch 3", "link_lost sysid 4"):
        assert needle in text, needle


def test_a_sample_without_the_service_mac_is_listed_as_forged_not_shown() -> None:
    key = b"k" * 32
    model = WatchModel(FID, service_key=key)
    state = EXAMPLES["state"].encode()
    state_key = keys.state(FID, 4)
    model.apply(state_key, state, auth.sample_attachment(b"x" * 32, state_key, state))  # another key
    model.apply(state_key, state, None)  # no MAC at all
    assert model.states == {} and model.forged == 2
    text = render_plain(model, "ep")
    assert "2 forged sample(s) rejected" in text and f"FORGED {state_key}" in text
    model.apply(state_key, state, auth.sample_attachment(key, state_key, state))
    assert list(model.states) == [4] and model.forged == 2
    assert "NOT VERIFIED" in render_plain(WatchModel(FID), "ep")
