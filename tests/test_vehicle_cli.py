"""``vehicle-sim`` as a subprocess (start-up lines, signals, exit codes); fleet file and key file edges."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from protocol.link.signing import SigningKeyError, key_from_passphrase, load_key_file, parse_key
from protocol.mavlink import mavlink2 as ml
from tests.conftest import REPO, FleetProcess, control
from vehicle_sim.config import ConfigError, build_config, load_fleet_file

pytestmark = pytest.mark.timeout(60)

EPHEMERAL = ["--base-port", "0", "--no-out"]


def _run(*args: str, timeout: float = 20.0) -> tuple[int, str, str]:
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "vehicle_sim.cli", *args], capture_output=True, text=True,
                       cwd=REPO, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def test_sigint_exits_zero_with_startup_and_stats_lines(fleet_process_factory: Any,
                                                         client_factory: Any) -> None:
    fp: FleetProcess = fleet_process_factory("--count", "2", *EPHEMERAL, "--control-port", "0")
    assert sorted(fp.ports) == [1, 2]
    assert all(line.endswith("-> (no outs)") for line in fp.lines if line.startswith("vehicle "))
    assert fp.control_port is not None
    c = client_factory(fp.ports[2])  # the real process answers on sysid 2's port
    c.heartbeat()
    _, hb = c.wait_for(lambda m: m.get_type() == "HEARTBEAT", timeout=5)
    assert hb.get_srcSystem() == 2 and hb.type == ml.MAV_TYPE_FIXED_WING
    assert control(fp.control_port, "ping") == "pong"
    assert json.loads(control(fp.control_port, "ports"))["vehicles"] == {"1": fp.ports[1], "2": fp.ports[2]}
    t0 = time.monotonic()
    fp.signal(signal.SIGINT)
    rc, out, err = fp.wait(timeout=5)
    elapsed = time.monotonic() - t0
    print(f"SIGINT -> exit {rc} in {elapsed:.2f} s")
    assert rc == 0 and elapsed < 3.0
    assert "stats: steps=" in out
    assert "Traceback" not in err


def test_sigterm_exits_zero_and_sigusr1_restores_links(fleet_process_factory: Any,
                                                       client_factory: Any) -> None:
    fp: FleetProcess = fleet_process_factory("--count", "1", *EPHEMERAL, "--control-port", "0")
    assert fp.control_port is not None
    assert control(fp.control_port, "cut 1") == "ok 1 SIM_LINK_CUT 1"
    c = client_factory(fp.ports[1])
    c.heartbeat()
    time.sleep(0.5)
    assert c.messages() == []  # cut: silent
    fp.signal(signal.SIGUSR1)  # out-of-band restore
    deadline = time.monotonic() + 3
    while not c.messages("HEARTBEAT"):
        assert time.monotonic() < deadline, "SIGUSR1 did not restore the link"
        c.heartbeat()
        time.sleep(0.1)
    assert control(fp.control_port, "get 1 SIM_LINK_CUT") == "ok 1 SIM_LINK_CUT 0"
    fp.signal(signal.SIGTERM)
    rc, _, err = fp.wait(timeout=5)
    assert rc == 0 and "Traceback" not in err


def test_duration_stops_by_itself() -> None:
    rc, out, err = _run("--count", "1", *EPHEMERAL, "--duration", "0.5")
    assert rc == 0, err
    assert out.splitlines()[0].startswith("vehicle 1: sysid 1 udp 127.0.0.1:")
    assert out.splitlines()[-1].startswith("stats: ")


@pytest.mark.parametrize(
    ("toml", "field"),
    [
        ("count = 3\nbogus = 1\n", "bogus"),
        ("count = 0\n", "count"),
        ("[params]\nGUID_TIMOUT = 1\n", "GUID_TIMOUT"),
        ("[[faults]]\nat_s = 1\nsysid = 9\nparam = 'SIM_LINK_CUT'\nvalue = 1\n", "faults[0].sysid"),
        ("outs = ['203.0.113.5:14550']\n", "outs"),
        ("count = [\n", "not valid TOML"),
        ("[telemetry]\nheartbeat_hz = -1\n", "telemetry.heartbeat_hz"),
        ("count = 3\n[formation]\noffsets_ne_m = [[10.0, 10.0]]\n", "formation.offsets_ne_m"),
        ("count = 2\n[formation]\noffsets_ne_m = [[nan, 0.0]]\n", "formation.offsets_ne_m"),
    ],
)
def test_bad_fleet_file_exits_2_naming_the_field(tmp_path: Path, toml: str, field: str) -> None:
    f = tmp_path / "fleet.toml"
    f.write_text(toml)
    rc, out, err = _run("--config", str(f), "--base-port", "0", "--duration", "2")  # bounded either way
    assert rc == 2
    assert field in err and "Traceback" not in err
    assert out == ""


@pytest.mark.parametrize(
    "args",
    [["--count", "0"], ["--out", "192.0.2.10:14550"], ["--bind", "0.0.0.0"], ["--frobnicate"],
     ["--count", "x"], ["--signing-key", "/nonexistent/key"]],
)
def test_bad_arguments_exit_2_without_traceback(args: list[str]) -> None:
    rc, _, err = _run(*args, "--base-port", "0", "--duration", "2")
    assert rc == 2 and "Traceback" not in err and err.strip()


def test_example_fleet_file_is_valid() -> None:
    cfg = load_fleet_file(REPO / "vehicle_sim" / "fleet_example.toml")
    assert cfg.count == 5 and cfg.params_for(3)["WP_LOITER_RAD"] == 150
    assert [f.param for f in cfg.faults][-1] == "SIM_LINK_CUT"


def test_cli_overrides_and_remote_rule() -> None:
    cfg = build_config({"count": 2}, {"count": 4, "base_port": 0, "outs": []})
    assert cfg.count == 4 and cfg.outs == []
    with pytest.raises(ConfigError, match="allow-remote"):
        build_config({"outs": ["198.51.100.7:14550"]})
    assert build_config({"outs": ["198.51.100.7:14550"], "allow_remote": True}).out_addresses() == [
        ("198.51.100.7", 14550)]
    with pytest.raises(ConfigError, match="restore_at_s"):
        build_config({"faults": [{"at_s": 2, "param": "SIM_LINK_CUT", "value": 1, "restore_at_s": 1}]})


def test_signing_key_formats(tmp_path: Path) -> None:
    raw = bytes(range(1, 33))
    assert parse_key(raw) == raw
    assert parse_key((raw.hex() + "\n").encode()) == raw
    assert parse_key(b"my fleet passphrase\n") == key_from_passphrase("my fleet passphrase")
    import hashlib
    assert key_from_passphrase("abc") == hashlib.sha256(b"abc").digest()  # MAVProxy 'signing setup abc'
    with pytest.raises(SigningKeyError, match="all-zero"):
        parse_key(bytes(32))
    with pytest.raises(SigningKeyError, match="empty"):
        parse_key(b"  \n")
    f = tmp_path / "k"
    f.write_bytes(b"")
    with pytest.raises(SigningKeyError, match=str(f)):
        load_key_file(f)
    rc, _, err = _run("--signing-key", str(f), *EPHEMERAL)
    assert rc == 2 and "empty" in err


def test_closed_stdout_does_not_stop_the_fleet() -> None:
    """`vehicle-sim ... | true`: the reader is gone; the fleet runs its duration and exits 0 quietly."""
    proc = subprocess.run(
        f"{sys.executable} -m vehicle_sim.cli --count 1 --base-port 0 --no-out --duration 1.0 | true;"
        ' echo "rc=${PIPESTATUS[0]}" >&2',
        shell=True, executable="/bin/bash", capture_output=True, text=True, timeout=60,
    )
    assert "Traceback" not in proc.stderr and "BrokenPipeError" not in proc.stderr, proc.stderr
    assert "rc=0" in proc.stderr


def test_fleet_file_offsets_place_the_followers() -> None:
    """``formation.offsets_ne_m`` replaces the spacing preset: follower i starts at its (north, east)."""
    from vehicle_sim.config import build_config
    from vehicle_sim.fleet import Fleet

    cfg = build_config({"count": 3, "base_port": 0,
                        "formation": {"heading_deg": 90.0, "offsets_ne_m": [[-20.0, 5.0], [30.0, -40.0]]}})
    states = [v.state for v in Fleet(cfg).vehicles]
    got = [(round(s.north_m, 9), round(s.east_m, 9)) for s in states]
    assert got == [(0.0, 0.0), (-20.0, 5.0), (30.0, -40.0)]


@pytest.mark.parametrize(("count", "noun"), [("1", "1 vehicle,"), ("3", "3 vehicles,")])
def test_fleet_ready_line_counts_vehicles_in_english(count: str, noun: str) -> None:
    rc, out, err = _run("--count", count, *EPHEMERAL, "--duration", "0.3")
    assert rc == 0, err
    ready = [line for line in out.splitlines() if line.startswith("fleet ready:")]
    assert len(ready) == 1 and ready[0].startswith(f"fleet ready: {noun} physics"), ready


def test_exit_stats_line_is_short_for_a_large_fleet() -> None:
    """One line of at most 120 characters, whatever the fleet size (per-vehicle counters: `stats`)."""
    rc, out, err = _run("--count", "20", *EPHEMERAL, "--duration", "0.5")
    assert rc == 0, err
    last = out.splitlines()[-1]
    print(f"{len(last)} chars: {last}")
    assert last.startswith("stats: steps=") and " late=" in last and " errors=" in last
    assert len(last) <= 120
