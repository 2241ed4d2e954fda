"""The Fig. 15 security schema live on Zenoh: real processes (vehicle-sim, gcs serve / gcs demo, gcs router,
a plain eclipse-zenoh subscriber that never imports ``gcs``), loopback only, every endpoint a free port.
"""

from __future__ import annotations

import json
import math
import re
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.bus_support import Probe as ZenohProbe
from tests.bus_support import Router, endpoint, free_port, usrpwd
from tests.live_helpers import Proc, control, start_fleet, start_gcs

pytestmark = pytest.mark.slow

STARTED = re.compile(r"^gcs: formation started")


@pytest.fixture
def procs() -> Iterator[list[Any]]:
    started: list[Any] = []
    yield started
    for p in reversed(started):
        if isinstance(p, Proc):
            p.kill()
        elif isinstance(p, ZenohProbe):
            p.stop()
        elif isinstance(p, Router) and p.proc.poll() is None:
            p.kill()


def test_demo_link_loss_rewire_rejoin_then_failure_isolation(tmp_path: Path, procs: list[Any]) -> None:
    """``gcs demo`` end to end (Figs. 13 and 14 live): UAV 4's link cut is detected and the rewired graph
    applied within 0.5 s of its last frame, a third-party subscriber decodes the topology event, the
    others hold within 5 m, UAV 4 loiters by itself and rejoins; its failure isolates it and the rest
    recovers. The demo ends by itself with exit 0 in under 2 minutes."""
    ep = endpoint(free_port())
    out = tmp_path / "demo-out"
    demo = Proc("gcs.cli", ["demo", "--out", str(out), "--zenoh-listen", ep])
    procs.append(demo)
    demo.wait_line(r"^gcs: zenoh peer", 30.0)
    probe = ZenohProbe(ep, "formation/demo/event", usrpwd=usrpwd()).wait_ready()
    procs.append(probe)
    demo.wait_line(r"^== gcs demo: summary ==", 150.0)
    rc = demo.proc.wait(60.0)  # it ends by itself (the figures are written after the summary)
    assert rc == 0, demo.text()
    end = probe.stop()
    report = json.loads((out / "report.json").read_text())
    failed = {k: v for k, v in report["checks"].items() if not v["ok"]}
    assert not failed, (failed, demo.text())
    (cut,) = [r for r in report["link_loss"] if r["drill"]]
    assert cut["sysid"] == 5 and cut["uav"] == 4
    assert 0.0 < cut["latency_s"] <= 0.5, cut
    assert report["wall_time_s"] < 120.0
    # the subscriber decoded the link-loss decision with protocol.messages alone, without gcs
    assert end["gcs_loaded"] is False
    lost = [s["payload"] for s in probe.samples("frftc.event/1") if s["payload"]["kind"] == "link_lost"]
    assert any(p["sysid"] == 5 and p["after"]["lost"] == [5] and all(5 not in e for e in p["after"]["edges"])
               for p in lost), lost
    assert not [s for s in probe.samples() if s["error"] is not None]
    # every event is in the JSONL log, in order, as in the report
    logged = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert [e["kind"] for e in logged] == [e["kind"] for e in report["events"]]
    kinds = [e["kind"] for e in logged]
    assert kinds.index("link_lost") < kinds.index("rejoin") < kinds.index("isolate")
    for png in ("trajectories.png", "errors.png", "ace.png"):
        assert (out / png).stat().st_size > 10_000
    print("demo:", {k: v.get("latency_s", v.get("t_s")) for k, v in report["checks"].items()})


def _serve(tmp_path: Path, procs: list[Any], *zenoh_args: str) -> tuple[Proc, Path, int]:
    """5 vehicles and ``gcs serve`` with the schema and zenoh; returns (gcs, event log, control port)."""
    log = tmp_path / "events.jsonl"
    cfg = tmp_path / "serve.toml"
    cfg.write_text(f"formation_id = 't{free_port()}'\n[security]\nevent_log = '{log}'\n"
                   "[status]\ninterval_s = 1.0\n")
    gcs, port = start_gcs("--config", str(cfg), "--listen", "127.0.0.1:0", "--no-forward", "--no-tlog",
                          *zenoh_args)
    procs.append(gcs)
    fleet, _, ctl = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}",
                                "--control-port", "0")
    procs.append(fleet)
    gcs.wait_line(STARTED, 30.0)
    assert ctl is not None
    return gcs, log, ctl


def _formation_id(gcs: Proc) -> str:
    m = gcs.wait_line(r"keys formation/([^/]+)/\*\*", 5.0)
    return m.group(1)


def _malformed(fid: str) -> list[tuple[str, bytes]]:
    """1,000 queries on cmd/**: bad JSON, wrong schema, unknown vehicles, out-of-range values, wrong keys."""
    base = f"formation/{fid}/cmd/"

    def cmd(verb: str, **fields: Any) -> tuple[str, bytes]:
        return base + verb, json.dumps({"schema": "frftc.cmd/1", "cmd": verb, **fields}).encode()

    kinds: list[tuple[str, bytes]] = [
        (base + "isolate", b"{"), (base + "isolate", b"\xff\xfe\x00"), (base + "rejoin", b"[]"),
        (base + "drill", b"null"), (base + "set_topology", b'{"schema": "frftc.cmd/1"}'),
        (base + "isolate", json.dumps({"schema": "frftc.cmd/9", "cmd": "isolate", "sysid": 3}).encode()),
        cmd("isolate", sysid=9), cmd("isolate", sysid=1), cmd("rejoin", sysid=0), cmd("isolate", sysid="3"),
        cmd("isolate", sysid=3.0), cmd("isolate", sysid=3, extra=1),
        cmd("drill", drill={"kind": "link_loss", "sysid": 3, "duration_s": 1e9}),
        cmd("drill", drill={"kind": "link_loss", "sysid": 300, "duration_s": 5}),
        cmd("drill", drill={"kind": "link_loss", "sysid": 9, "duration_s": 5}),
        cmd("drill", drill={"kind": "fault", "sysid": 3, "type": "constant", "mu_p": 2.0, "mu_b": 0.1}),
        cmd("drill", drill={"kind": "fault", "sysid": 3, "type": "sincos", "mu_p": 0.5, "mu_b": 0.5}),
        cmd("drill", drill={"kind": "link_loss", "sysid": 3, "at_s": -1, "duration_s": 5}),
        cmd("set_topology", preset="ring"), cmd("set_topology", edges=[[2, 2]], pinned=[2]),
        cmd("set_topology", edges=[[2, 3]], pinned=[9]), cmd("set_topology", edges=[[2, 3]], pinned=[]),
        (base + "rejoin", cmd("isolate", sysid=3)[1]), (base + "bogus", cmd("isolate", sysid=3)[1]),
        (base + "isolate", b'{"schema": "frftc.cmd/1", "cmd": "isolate", "sysid": NaN}'),
    ]
    return [kinds[i % len(kinds)] for i in range(1000)]


def test_a_thousand_malformed_commands_are_answered_and_change_nothing(tmp_path: Path,
                                                                       procs: list[Any]) -> None:
    """Every malformed command gets an error reply; the graph, the modes and the formation do not move."""
    import zenoh

    ep = endpoint(free_port())
    gcs, log, _ = _serve(tmp_path, procs, "--zenoh-listen", ep)
    fid = _formation_id(gcs)
    from gcs.bus import auth

    creds = auth.load()

    def session_of(role: str) -> zenoh.Session:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([ep]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": role,
                                                              "password": creds.password(role)}))
        return zenoh.open(conf)

    # each verb goes in a session of its role; a key no role may query (cmd/bogus) is dropped by the
    # access control: no reply at all, counted apart
    errors = oks = silent = dropped = 0
    with session_of("operate") as session, session_of("drill") as drill_session:
        deadline = time.monotonic() + 15.0  # the client connects in the background: wait for an answer
        while not [r for r in session.get(f"formation/{fid}/config", timeout=1.0) if r.ok is not None]:
            assert time.monotonic() < deadline, "the ground station's config queryable never answered"
            time.sleep(0.1)
        t0 = time.monotonic()
        for key, payload in _malformed(fid):
            via = drill_session if key.endswith("/cmd/drill") else session
            replies = list(via.get(key, payload=payload, timeout=5.0))
            if not replies:
                if key.endswith("/cmd/bogus"):
                    dropped += 1
                else:
                    silent += 1
            for r in replies:
                if r.ok is not None:
                    oks += 1
                else:
                    errors += 1
        took = time.monotonic() - t0
        states = []
        sub = session.declare_subscriber(f"formation/{fid}/state/*",
                                         lambda s: states.append(s.payload.to_bytes()))
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    print(f"1000 malformed commands in {took:.1f} s: {errors} error replies, {oks} ok, {silent} unanswered, "
          f"{dropped} dropped by the access control")
    bogus = sum(1 for key, _ in _malformed(fid) if key.endswith("/cmd/bogus"))
    assert (errors, oks, silent, dropped) == (1000 - bogus, 0, 0, bogus)
    decisions = [e for e in map(json.loads, log.read_text().splitlines())
                 if e["kind"] not in ("service_started", "bus_connected", "vehicle_acquired",
                                      "command_rejected")]
    assert decisions == []  # no decision, no drill, no mode command
    followers = [json.loads(b) for b in states if json.loads(b)["role"] == "follower"]
    assert len(followers) > 40
    assert all(f["status"] == "ACTIVE" and f["mode"] == "GUIDED" and math.hypot(*f["error_m"]) < 5.0
               for f in followers)
    assert not [line for line in gcs.out if "link lost" in line or "isolate" in line]


def test_router_killed_and_restarted_the_service_flies_on_logs_everything_and_resumes(
        tmp_path: Path, procs: list[Any]) -> None:
    """``gcs serve --zenoh-connect`` to a ``gcs router``: SIGKILL the router, cut a vehicle meanwhile (its
    decision cannot be published), restart the router: the service never stopped ticking, the JSONL log
    holds the decision, and a subscriber gets state again."""
    port = free_port()
    router = Router(port)
    procs.append(router)
    gcs, log, ctl = _serve(tmp_path, procs, "--zenoh-connect", endpoint(port))
    fid = _formation_id(gcs)
    probe = ZenohProbe(endpoint(port), f"formation/{fid}/state/*", usrpwd=usrpwd()).wait_ready()
    procs.append(probe)
    deadline = time.monotonic() + 15.0
    while not probe.samples("frftc.state/1"):
        assert time.monotonic() < deadline, "no state through the router"
        time.sleep(0.1)
    probe.stop()
    router.kill()
    assert control(ctl, "cut 5").startswith("ok")
    m = gcs.wait_line(r"^gcs t=([\d.]+)s: link_lost: follower 5", 10.0)
    t_cut = float(m.group(1))
    control(ctl, "restore 5")
    router2 = Router(port)
    procs.append(router2)
    probe2 = ZenohProbe(endpoint(port), f"formation/{fid}/state/*", usrpwd=usrpwd()).wait_ready()
    procs.append(probe2)
    deadline = time.monotonic() + 15.0
    while not probe2.samples("frftc.state/1"):
        assert time.monotonic() < deadline, f"publishing did not resume after the restart:\n{gcs.text()}"
        time.sleep(0.1)
    # the tick never stopped: status lines kept coming through the outage, and it still runs
    status = re.compile(r"^gcs t=([\d.]+)s: \d/5 vehicles")
    status_t = [float(x.group(1)) for line in gcs.out if (x := status.match(line))]
    assert any(t > t_cut for t in status_t) and gcs.proc.poll() is None
    events = [json.loads(line) for line in log.read_text().splitlines()]
    kinds = [(e["kind"], e.get("sysid")) for e in events]
    assert ("link_lost", 5) in kinds, kinds
    assert ("bus_disconnected", None) in kinds
    assert gcs.stop(signal.SIGINT) == 0
    tail = [json.loads(line)["kind"] for line in log.read_text().splitlines()][-1]
    assert tail == "service_stopped"
