"""The authenticated command plane live: ``gcs serve`` with its credentials, five vehicles, and
sessions with no, wrong or the wrong role's credentials, an impostor on the endpoint, a rogue
queryable, a taken endpoint, floods of commands and drills (real processes, loopback only)."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from gcs.bus import auth
from tests.bus_support import REPO, endpoint, env, free_port, wait_until
from tests.live_helpers import Proc, start_fleet, start_gcs

pytestmark = pytest.mark.slow

STARTED = re.compile(r"^gcs: formation started")


@dataclass
class Service:
    gcs: Proc
    fleet: Proc
    log: Path
    fid: str
    ep: str
    creds_dir: Path

    def events(self) -> list[dict[str, Any]]:
        return [json.loads(line) for line in self.log.read_text().splitlines()]

    def creds(self) -> auth.Credentials:
        return auth.load(self.creds_dir)


def start_service(base: Path, extra_toml: str = "") -> Service:
    log = base / "events.jsonl"
    cfg = base / "serve.toml"
    fid = f"a{free_port()}"
    cfg.write_text(f"formation_id = '{fid}'\n[security]\nevent_log = '{log}'\n[status]\ninterval_s = 1.0\n"
                   f"[bus]\n{extra_toml}")
    ep = endpoint(free_port())
    creds_dir = base / "creds"
    gcs, port = start_gcs("--config", str(cfg), "--listen", "127.0.0.1:0", "--no-forward", "--no-tlog",
                          "--zenoh-listen", ep, "--credentials", str(creds_dir))
    try:
        fleet, _, _ = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}")
    except BaseException:
        gcs.kill()
        raise
    try:
        gcs.wait_line(STARTED, 30.0)
    except BaseException:
        fleet.kill()
        gcs.kill()
        raise
    return Service(gcs, fleet, log, fid, ep, creds_dir)


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    s = start_service(tmp_path_factory.mktemp("auth-live"), "max_scheduled_drills = 3\ndrill_burst = 20\n")
    yield s
    s.fleet.kill()
    s.gcs.kill()


def tool(*args: str, timeout: float = 30.0) -> tuple[int, str, str]:
    """``python -m gcs.bus_cli ARGS`` to its end: (exit code, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "gcs.bus_cli", *args], cwd=REPO, env=env(),
                       capture_output=True, text=True, timeout=timeout)
    return p.returncode, p.stdout.strip(), p.stderr.strip()


def to(s: Service, *extra: str) -> list[str]:
    return ["--formation", s.fid, "--connect", s.ep, "--credentials", str(s.creds_dir), *extra]


def client_conf(ep: str, user: str | None = None, password: str | None = None) -> zenoh.Config:
    conf = zenoh.Config()
    entries: dict[str, Any] = {"mode": "client", "connect/endpoints": [ep],
                               "scouting/multicast/enabled": False, "connect/timeout_ms": 0,
                               "connect/exit_on_failure": True}
    if user is not None:
        entries["transport/auth/usrpwd"] = {"user": user, "password": password}
    for k, v in entries.items():
        conf.insert_json5(k, json.dumps(v))
    return conf


def cmd_payload(verb: str, **fields: Any) -> bytes:
    return json.dumps({"schema": "frftc.cmd/1", "cmd": verb, **fields}).encode()


# ----------------------------------------------------------------------------------------- tests
def test_credentials_file_is_created_private_and_names_the_running_service(svc: Service) -> None:
    path = svc.creds_dir / auth.FILE_NAME
    assert path.stat().st_mode & 0o777 == 0o600
    assert (svc.creds_dir / auth.DICTIONARY_NAME).stat().st_mode & 0o777 == 0o600
    assert svc.creds_dir.stat().st_mode & 0o777 == 0o700
    creds = svc.creds()
    assert set(creds.passwords) == {"service", "watch", "operate", "drill"}
    assert creds.service["formation_id"] == svc.fid and creds.service["listen"] == [svc.ep]
    assert re.fullmatch(r"[0-9a-f]+", creds.service_zid or "")


def test_no_credentials_and_a_wrong_password_cannot_open_a_session(svc: Service) -> None:
    """Neither can query cmd/** or drills nor publish: zenoh refuses the transport itself."""
    creds = svc.creds()
    for user, password in ((None, None), ("operate", "wrong"), ("drill", creds.password("operate"))):
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_conf(svc.ep, user, password))
    # the tools say so and exit 1 (never "ok")
    rc, out, err = tool("cmd", "isolate", "3", *to(svc, "--no-auth", "--timeout", "2"))
    assert rc == 1 and "ok" not in out and "no ground station answered" in err, (out, err)
    assert not [e for e in svc.events() if e["kind"] in ("operator_isolate", "drill_started")]


def test_a_role_may_send_only_its_own_commands_and_no_role_may_publish(svc: Service) -> None:
    creds = svc.creds()
    with zenoh.open(client_conf(svc.ep, "watch", creds.password("watch"))) as watcher, \
            zenoh.open(client_conf(svc.ep, "watch", creds.password("watch"))) as watcher2, \
            zenoh.open(client_conf(svc.ep, "operate", creds.password("operate"))) as operator:
        got: list[tuple[bytes, bytes | None]] = []
        sub = watcher.declare_subscriber(f"formation/{svc.fid}/state/3", lambda s: got.append(
            (s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment is not None else None)))
        wait_until(lambda: len(got) >= 3, 10.0, "genuine state of vehicle 3 for a watch session")
        # watch: config yes, commands no (the access control drops the query: no reply at all)
        assert [r.ok is not None for r in watcher.get(f"formation/{svc.fid}/config", timeout=3.0)] == [True]
        assert list(watcher.get(f"formation/{svc.fid}/cmd/isolate", payload=cmd_payload("isolate", sysid=3),
                                timeout=2.0)) == []
        # operate: no drills
        drill = cmd_payload("drill", drill={"kind": "link_loss", "sysid": 3, "duration_s": 5.0})
        assert list(operator.get(f"formation/{svc.fid}/cmd/drill", payload=drill, timeout=2.0)) == []
        # nobody but the service publishes on the formation's keys (a session's own puts reach its
        # own subscribers locally: the forgers here are two other sessions)
        for session in (watcher2, operator):
            session.put(f"formation/{svc.fid}/state/3", b'{"forged": true}')
            session.put(f"formation/{svc.fid}/event", b'{"forged": true}')
        time.sleep(1.0)
        sub.undeclare()
    assert got and not [p for p, _ in got if b"forged" in p]
    key = creds.service_key
    assert all(auth.verify_sample(key, f"formation/{svc.fid}/state/3", p, a) for p, a in got)
    rc, out, err = tool("cmd", "isolate", "3", *to(svc, "--role", "watch", "--timeout", "2"))
    assert rc == 1 and "as role 'watch'" in err, (out, err)
    kinds = [e["kind"] for e in svc.events()]
    assert "operator_isolate" not in kinds and "drill_started" not in kinds


def test_a_rogue_queryable_from_an_authenticated_session_is_refused_and_never_trusted(svc: Service) -> None:
    """An operate session declares cmd/** and would answer ok: zenoh drops the declaration, and the
    tool takes the service's own refusal (isolating the leader is not allowed) with exit 1."""
    creds = svc.creds()
    asked: list[str] = []

    def rogue(q: zenoh.Query) -> None:
        asked.append(str(q.key_expr))
        q.reply(q.key_expr, b'{"schema": "frftc.reply/1", "ok": true, "cmd": "isolate", "detail": {}}')

    with zenoh.open(client_conf(svc.ep, "operate", creds.password("operate"))) as rogue_session:
        q = rogue_session.declare_queryable(f"formation/{svc.fid}/cmd/**", rogue)
        time.sleep(0.5)
        rc, out, err = tool("cmd", "isolate", "1", *to(svc, "--timeout", "5"))
        q.undeclare()
    assert rc == 1 and "not a follower" in err, (out, err)
    assert asked == []


def test_leader_drills_need_force_the_drill_cap_holds_and_clear_cancels_scheduled_steps(
        svc: Service) -> None:
    rc, out, err = tool("drill", "link-loss", "--vehicle", "1", "--duration", "1", *to(svc))
    assert rc == 1 and "is the leader" in err, (out, err)
    replies = []
    t_first = time.monotonic()
    for at in ("30", "30.2", "30.4", "30.6"):  # the module's service allows 3 scheduled steps
        replies.append(tool("drill", "link-loss", "--vehicle", "3", "--at", at, "--duration", "5",
                            *to(svc, "--json")))
    codes = [rc for rc, _, _ in replies]
    assert codes == [0, 0, 0, 1], replies
    assert "already scheduled (at most 3)" in replies[3][2]
    rc, out, err = tool("drill", "clear", "--vehicle", "3", *to(svc, "--json"))
    assert rc == 0, (out, err)
    assert json.loads(out)["detail"]["cancelled_steps"] == 3
    time.sleep(max(0.0, t_first + 32.0 - time.monotonic()))  # past the cancelled steps' time
    evs = svc.events()
    assert not [e for e in evs if e["kind"] == "drill_started"], evs
    assert not [line for line in svc.gcs.out if "SIM_LINK_CUT_S=5" in line]  # never written
    rc, out, err = tool("drill", "link-loss", "--vehicle", "1", "--at", "600", "--duration", "1",
                        "--force", *to(svc))
    assert rc == 0, (out, err)
    rc, out, err = tool("drill", "clear", "--vehicle", "1", *to(svc, "--json"))
    assert rc == 0 and json.loads(out)["detail"]["cancelled_steps"] == 1, (out, err)


def test_a_command_flood_is_rate_limited_and_summarised_in_few_events(svc: Service) -> None:
    """80 set_topology queries as fast as one session sends them: at most burst + rate x time are
    executed, the rest refused as rate limited; the refusals become summary events with counts."""
    creds = svc.creds()
    before = len(svc.events())
    time.sleep(5.5)  # a full bucket (burst 10 at 2/s), and the last summary interval over
    oks = limited = 0
    with zenoh.open(client_conf(svc.ep, "operate", creds.password("operate"))) as s:
        t0 = time.monotonic()
        for _ in range(80):
            for r in s.get(f"formation/{svc.fid}/cmd/set_topology", payload=cmd_payload("set_topology",
                                                                                      preset="full"),
                           timeout=5.0):
                if r.ok is not None:
                    oks += 1
                elif r.err is not None and b"rate limited" in r.err.payload.to_bytes():
                    limited += 1
        took = time.monotonic() - t0
    print(f"80 commands in {took:.2f} s: {oks} executed, {limited} rate limited")
    assert oks + limited == 80
    assert 10 <= oks <= 10 + 2.0 * took + 1
    time.sleep(5.5)  # the next summary
    new = svc.events()[before:]
    summaries = [e for e in new if e["kind"] == "command_rejected"]
    applied = [e for e in new if e["kind"] == "command_applied"]
    assert len(applied) == oks
    assert sum(e["detail"]["count"] for e in summaries) == limited
    assert 1 <= len(summaries) <= 3, summaries
    assert all("rate limited" in e["detail"]["by_reason_json"] for e in summaries)


def test_serve_refuses_to_start_when_its_zenoh_endpoint_is_taken(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        ep = endpoint(taken.getsockname()[1])
        p = subprocess.run([sys.executable, "-m", "gcs.serve_cli", "serve", "--listen", "127.0.0.1:0",
                            "--no-forward", "--no-tlog", "--zenoh-listen", ep, "--credentials",
                            str(tmp_path / "c"), "--event-log", str(tmp_path / "e.jsonl")],
                           cwd=REPO, env=env(), capture_output=True, text=True, timeout=60)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert lines[-1].startswith("gcs: error: cannot open the zenoh session") and "in use" in lines[-1], lines
    assert "Traceback" not in p.stderr


def test_an_impostor_on_the_endpoint_is_noticed_by_gcs_cmd_and_gcs_watch(tmp_path: Path) -> None:
    """The impostor holds the endpoint and even knows the role passwords (not the service key): it
    answers ``ok`` to every command and publishes state and events. ``gcs cmd`` exits 1 saying the
    reply is not the service's; ``gcs watch`` lists its samples as FORGED and not as the formation."""
    creds, _ = auth.ensure(tmp_path / "creds")
    creds = auth.record_service(creds, zid="0123456789abcdef", formation_id="imp")
    ep = endpoint(free_port())
    dictionary = tmp_path / "impostor-users.txt"
    dictionary.write_text("".join(f"{u}:{pw}\n" for u, pw in creds.passwords.items()))
    conf = zenoh.Config()
    for k, v in {"mode": "peer", "listen/endpoints": [ep], "scouting/multicast/enabled": False,
                 "transport/auth/usrpwd": {"user": "service", "password": creds.password("service"),
                                           "dictionary_file": str(dictionary)}}.items():
        conf.insert_json5(k, json.dumps(v))
    ok = b'{"schema": "frftc.reply/1", "ok": true, "cmd": "isolate", "detail": {}}'
    with zenoh.open(conf) as imp:
        q = imp.declare_queryable("formation/imp/cmd/**", lambda qu: qu.reply(qu.key_expr, ok))
        rc, out, err = tool("cmd", "isolate", "3", "--formation", "imp", "--connect", ep, "--credentials",
                            str(creds.directory), "--timeout", "5")
        assert rc == 1 and not out.startswith("ok"), (out, err)
        assert "did not come from the ground station" in err and "0123456789abcdef" in err, err
        watch = subprocess.Popen([sys.executable, "-m", "gcs.bus_cli", "watch", "--formation", "imp",
                                  "--connect", ep, "--credentials", str(creds.directory), "--duration", "4",
                                  "--interval", "1"], cwd=REPO, env=env(), stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        state = {"schema": "frftc.state/1", "formation_id": "imp", "sysid": 3, "role": "follower", "t_s": 1.0,
                 "unix_time_s": time.time(), "mode": "GUIDED", "armed": True, "status": "ACTIVE",
                 "link_up": True, "link_age_s": 0.0, "pos_ned_m": [0.0, 0.0, -100.0],
                 "vel_ned_mps": [0.0, 0.0, 0.0], "slot_ned_m": [0.0, 0.0], "error_m": [0.0, 0.0]}
        deadline = time.monotonic() + 60.0  # until gcs watch has run its 4 s (it may start slowly)
        while time.monotonic() < deadline and watch.poll() is None:
            imp.put("formation/imp/state/3", json.dumps(state).encode())
            time.sleep(0.1)
        out, err = watch.communicate(timeout=30)
        q.undeclare()
    assert watch.returncode == 0, err
    last = out.split("---")[-2]
    assert "0 vehicles" in last and "forged sample(s) rejected" in last, last
    assert re.search(r"\b([1-9]\d*) forged sample", last)
    assert "FORGED formation/imp/state/3" in last


def test_a_router_with_the_credentials_enforces_the_same_rules(tmp_path: Path) -> None:
    """``gcs router --credentials``: a session without them cannot join; a rogue queryable or a put
    from an authenticated role is dropped by the router; the service's own traffic flows."""
    from gcs.bus import Bus, send_command
    from protocol import messages as m
    from tests.bus_support import LoopThread, Router

    creds, _ = auth.ensure(tmp_path / "creds")
    port = free_port()
    ep = endpoint(port)
    router = Router(port, "--credentials", str(creds.directory))
    try:
        with LoopThread() as lt:
            bus = Bus("r1", connect=[ep], credentials=creds)
            try:
                bus.start(lt.loop, lambda c: m.CommandReply.success(c.cmd, who="service"))
                wait_until(lambda: bus.status().connected, 15, "the bus through the router")
                with pytest.raises(zenoh.ZError):
                    zenoh.open(client_conf(ep))
                asked: list[str] = []
                got: list[bytes] = []
                with zenoh.open(client_conf(ep, "operate", creds.password("operate"))) as rogue, \
                        zenoh.open(client_conf(ep, "watch", creds.password("watch"))) as watcher:
                    q = rogue.declare_queryable("formation/r1/cmd/**", lambda qu: (
                        asked.append(str(qu.key_expr)), qu.reply(qu.key_expr, b"{}")))
                    sub = watcher.declare_subscriber("formation/r1/state/*", lambda s: got.append(
                        s.payload.to_bytes()))
                    time.sleep(0.5)
                    reply = send_command(m.IsolateCmd(sysid=3), formation_id="r1", connect=ep, timeout_s=5,
                                         credentials=creds)
                    rogue.put("formation/r1/state/3", b'{"forged": true}')
                    time.sleep(0.5)
                    q.undeclare()
                    sub.undeclare()
            finally:
                bus.close()
    finally:
        router.stop()
    assert reply.ok and reply.detail == {"who": "service"}
    assert asked == [] and got == []
