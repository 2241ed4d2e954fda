"""``gcs router``, ``gcs cmd`` and ``gcs drill`` (gcs.bus_cli): ready line and clean exit, the
command each CLI form builds, exit codes 0/1/2 and their messages.

Subprocesses run ``python -m gcs.bus_cli``; the argument-only cases call ``main(argv)`` in-process.
The station and the router hold the test session's credentials (conftest: $XDG_CONFIG_HOME), which
the tools read by themselves, as a user's tools do.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs import bus_cli
from gcs.bus import Bus, auth
from protocol import messages as m
from tests.bus_support import REPO, LoopThread, Router, endpoint, env, free_port, wait_until

FID = "t-cli"


@pytest.fixture(autouse=True)
def credentials() -> auth.Credentials:
    """The credentials a service creates on its first start (in the session's $XDG_CONFIG_HOME)."""
    return auth.ensure()[0]


def run_cli(*args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs.bus_cli", *args], cwd=REPO, env=env(),
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_router_prints_a_ready_line_and_exits_0_on_a_signal(sig: signal.Signals) -> None:
    port = free_port()
    router = Router(port)
    try:
        assert router.ready_line.startswith(f"gcs router: ready, listening on tcp/127.0.0.1:{port} (zid ")
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass  # it listens where it says
        t0 = time.monotonic()
        router.proc.send_signal(sig)
        rc = router.proc.wait(10)
        assert rc == 0 and time.monotonic() - t0 < 3.0
        assert "Traceback" not in router.proc.stderr.read()  # type: ignore[union-attr]
    finally:
        if router.proc.poll() is None:
            router.proc.kill()


def test_router_errors_exit_1_or_2_with_a_message() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        out = run_cli("router", "--listen", endpoint(taken.getsockname()[1]))
    assert out.returncode == 1
    assert out.stderr.startswith("gcs router: error: cannot listen on tcp/127.0.0.1:")
    assert "Address already in use" in out.stderr and "Traceback" not in out.stderr
    assert " at /" not in out.stderr  # zenoh's Rust source locations cut off (gcs.bus.zutil.first_line)
    out = run_cli("router", "--listen", "tcp/0.0.0.0:7447")
    assert out.returncode == 2 and "not a loopback address" in out.stderr


@pytest.fixture
def station() -> Iterator[tuple[str, list[m.Command]]]:
    """A bus on a loop answering commands: sysid 9 is refused, everything else applied."""
    ep = endpoint(free_port())
    calls: list[m.Command] = []

    def on_command(cmd: m.Command) -> m.CommandReply:
        calls.append(cmd)
        if getattr(cmd, "sysid", None) == 9:
            return m.CommandReply.failure(cmd.cmd, "sysid: 9 is not a vehicle of formation t-cli")
        return m.CommandReply.success(cmd.cmd, epoch=len(calls))

    with LoopThread() as lt:
        bus = Bus(FID, listen=[ep], credentials=auth.load())
        try:
            bus.start(lt.loop, on_command)
            wait_until(lambda: bus.status().connected, 10, "the bus session")
            yield ep, calls
        finally:
            bus.close()


def test_cmd_and_drill_subprocesses_reach_the_station(station: tuple[str, list[m.Command]]) -> None:
    ep, calls = station
    out = run_cli("cmd", "isolate", "4", "--formation", FID, "--connect", ep)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == 'ok: isolate {"epoch": 1}'
    out = run_cli("drill", "link-loss", "--vehicle", "4", "--at", "10", "--duration", "15",
                  "--formation", FID, "--connect", ep, "--json")
    assert out.returncode == 0, out.stderr
    assert m.CommandReply.from_json(out.stdout).ok
    link_loss = m.DrillCmd(drill=m.LinkLossDrill(sysid=4, at_s=10, duration_s=15))
    assert calls == [m.IsolateCmd(sysid=4), link_loss]
    out = run_cli("cmd", "rejoin", "9", "--formation", FID, "--connect", ep)
    assert out.returncode == 1
    assert out.stderr.strip() == ("gcs cmd rejoin: error: the ground station refused it: "
                                  "sysid: 9 is not a vehicle of formation t-cli")


def test_no_ground_station_exits_1_with_a_clear_message() -> None:
    ep = endpoint(free_port())  # nothing listens there
    t0 = time.monotonic()
    out = run_cli("cmd", "isolate", "4", "--connect", ep, "--timeout", "1")
    assert out.returncode == 1
    assert out.stderr.startswith(f"gcs cmd isolate: error: no ground station answered on {ep} within 1 s")
    assert "Traceback" not in out.stderr and time.monotonic() - t0 < 15


def test_a_router_without_a_station_is_no_answer_either() -> None:
    port = free_port()
    router = Router(port)
    try:
        rc = bus_cli.main(["drill", "clear", "--vehicle", "4", "--connect", endpoint(port), "--timeout", "1"])
        assert rc == 1
    finally:
        router.stop()


@pytest.mark.parametrize(("argv", "expected"), [
    (["cmd", "set-topology", "full"], m.SetTopologyCmd(preset="full")),
    (["cmd", "set-topology", "line"], m.SetTopologyCmd(preset="line")),
    (["cmd", "set-topology", "--edges", "2-3,3-4", "--pinned", "2", "--name", "pair"],
     m.SetTopologyCmd(edges=[(2, 3), (3, 4)], pinned=[2], name="pair")),
    (["cmd", "rejoin", "5"], m.RejoinCmd(sysid=5)),
    (["drill", "link-loss", "--vehicle", "4", "--duration", "15"],
     m.DrillCmd(drill=m.LinkLossDrill(sysid=4, duration_s=15))),
    (["drill", "fault", "--vehicle", "1", "--type", "sincos", "--mu", "0.8"],
     m.DrillCmd(drill=m.FaultDrill(sysid=1, type="sincos", mu_p=0.8, mu_b=0.8, period_s=20.0))),
    (["drill", "fault", "--vehicle", "1", "--type", "sincos"],
     m.DrillCmd(drill=m.FaultDrill(sysid=1, type="sincos", mu_p=0.9, mu_b=0.9, period_s=20.0))),
    (["drill", "fault", "--vehicle", "2", "--type", "constant", "--mu-p", "0.5", "--mu-b", "0.25",
      "--at", "3", "--duration", "30"],
     m.DrillCmd(drill=m.FaultDrill(sysid=2, type="constant", mu_p=0.5, mu_b=0.25, at_s=3, duration_s=30))),
    (["drill", "fault", "--vehicle", "3", "--type", "saturation", "--p-max", "30"],
     m.DrillCmd(drill=m.FaultDrill(sysid=3, type="saturation", p_max_n=30))),
    (["drill", "fault", "--vehicle", "4", "--type", "failure"],
     m.DrillCmd(drill=m.FaultDrill(sysid=4, type="failure"))),
    (["drill", "clear", "--vehicle", "4"], m.DrillCmd(drill=m.ClearDrill(sysid=4))),
])
def test_each_cli_form_sends_its_command(station: tuple[str, list[m.Command]], argv: list[str],
                                         expected: m.Command, capsys: pytest.CaptureFixture[str]) -> None:
    ep, calls = station
    assert bus_cli.main([*argv, "--formation", FID, "--connect", ep]) == 0, capsys.readouterr().err
    assert calls == [expected]
    assert capsys.readouterr().out.startswith(f"ok: {expected.cmd}")


@pytest.mark.parametrize(("argv", "message"), [
    (["cmd", "isolate", "300"], "sysid must lie in 1..254, got 300"),
    (["cmd", "isolate", "four"], "expected a vehicle sysid"),
    (["cmd", "set-topology", "star"], "invalid choice: 'star'"),
    (["cmd", "set-topology"], "give a preset (full|line), or both --edges"),
    (["cmd", "set-topology", "full", "--pinned", "2"], "not both"),
    (["cmd", "set-topology", "--edges", "2-2", "--pinned", "2"], "edges: (2, 2) joins a vehicle to itself"),
    (["cmd", "set-topology", "--edges", "2+3", "--pinned", "2"], "expected A-B"),
    (["drill", "link-loss", "--vehicle", "4"], "the following arguments are required: --duration"),
    (["drill", "link-loss", "--vehicle", "4", "--duration", "700"],
     "--duration: Input should be less than or equal to 600 (got 700.0)"),
    (["drill", "link-loss", "--vehicle", "4", "--duration", "5", "--at", "-2"],
     "--at: Input should be greater than or equal to 0 (got -2.0)"),
    (["drill", "fault", "--vehicle", "1", "--type", "constant"], "--type constant needs --mu"),
    (["drill", "fault", "--vehicle", "1", "--type", "constant", "--mu", "1.5"], "--mu-p: Input should be"),
    (["drill", "fault", "--vehicle", "1", "--type", "failure", "--mu", "0.5"], "takes no --mu"),
    (["drill", "fault", "--vehicle", "1", "--type", "sincos", "--mu", "0.5", "--mu-p", "0.2"], "not both"),
    (["drill", "fault", "--vehicle", "1", "--type", "constant", "--mu", "0.5", "--period", "3"],
     "--period applies to --type sincos only"),
    (["drill", "fault", "--vehicle", "1", "--type", "failure", "--p-max", "3"], "--p-max/--beta-max apply"),
    (["drill", "fault", "--vehicle", "1", "--type", "melt"], "invalid choice: 'melt'"),
    (["cmd", "isolate", "4", "--formation", "a/b"], "--formation: formation id 'a/b'"),
    (["cmd", "isolate", "4", "--connect", "tcp/192.0.2.1:7447"], "not a loopback address"),
    (["cmd", "isolate", "4", "--connect", "bogus"], "expected PROTOCOL/HOST:PORT"),
    (["cmd", "isolate", "4", "--timeout", "0"], "--timeout must be > 0"),
    (["watch", "--duration", "0"], "--duration must be > 0"),
    (["watch", "--connect", "tcp/192.0.2.1:7447", "--duration", "1"], "not a loopback address"),
    (["router", "--listen", "tcp/127.0.0.1:99999"], "port must be an integer in 0..65535"),
])
def test_bad_arguments_exit_2_with_one_message(argv: list[str], message: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert bus_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert "Traceback" not in err


def test_credentials_show_rotate_and_export(tmp_path: Path) -> None:
    d = tmp_path / "c"
    out = run_cli("credentials", "show", "--credentials", str(d))
    assert out.returncode == 2 and "gcs serve creates them on its first start" in out.stderr
    old, _ = auth.ensure(d)
    out = run_cli("credentials", "show", "--credentials", str(d))
    assert out.returncode == 0, out.stderr
    assert str(d / auth.FILE_NAME) in out.stdout and "operate: set_topology, isolate, rejoin" in out.stdout
    assert not [pw for pw in old.passwords.values() if pw in out.stdout]  # never prints a password
    out = run_cli("credentials", "rotate", "--credentials", str(d))
    assert out.returncode == 0 and "restart gcs serve" in out.stdout, out
    new = auth.load(d)
    assert new.passwords["operate"] != old.passwords["operate"] and new.service_key != old.service_key
    out = run_cli("credentials", "export", "watch", str(tmp_path / "w"), "--credentials", str(d))
    assert out.returncode == 0, out.stderr
    assert set(auth.load(tmp_path / "w").passwords) == {"watch"}
    # a watch-only copy cannot even build an operate session: exit 2 naming the missing user
    out = run_cli("cmd", "isolate", "3", "--credentials", str(tmp_path / "w"), "--timeout", "1")
    assert out.returncode == 2 and "no password for user 'operate'" in out.stderr, out.stderr


def test_rotated_credentials_lock_out_the_old_ones(tmp_path: Path) -> None:
    """A tool holding the old file after a rotation (and a service restarted with the new one)
    cannot connect at all: exit 1 with the hint that credentials are checked at connection."""
    d = tmp_path / "c"
    old_copy = tmp_path / "old"
    creds, _ = auth.ensure(d)
    auth.export_role(creds, "operate", old_copy)
    new = auth.rotate(d)
    ep = endpoint(free_port())
    with LoopThread() as lt:
        bus = Bus(FID, listen=[ep], credentials=new)
        try:
            bus.start(lt.loop, lambda c: m.CommandReply.success(c.cmd))
            wait_until(lambda: bus.status().connected, 10, "the bus session")
            stale = run_cli("cmd", "isolate", "3", "--formation", FID, "--connect", ep, "--credentials",
                            str(old_copy), "--timeout", "2")
            fresh = run_cli("cmd", "isolate", "3", "--formation", FID, "--connect", ep, "--credentials",
                            str(d), "--timeout", "5")
        finally:
            bus.close()
    assert stale.returncode == 1 and "refused at connection too" in stale.stderr, stale.stderr
    assert fresh.returncode == 0 and fresh.stdout.startswith("ok: isolate"), fresh.stderr
