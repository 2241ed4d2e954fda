"""Operator commands through a running ``gcs serve`` over Zenoh (real processes, loopback only)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.bus_support import REPO, endpoint, env, free_port, wait_until
from tests.live_helpers import Proc, start_fleet, start_gcs

pytestmark = pytest.mark.slow

STARTED = re.compile(r"^gcs: formation started")


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in reversed(started):
        p.kill()


def serve(tmp_path: Path, procs: list[Proc], *extra: str) -> tuple[Proc, Path, str, str]:
    """5 vehicles and ``gcs serve`` with the schema on a free zenoh port; (gcs, event log, fid, endpoint)."""
    log = tmp_path / "events.jsonl"
    cfg = tmp_path / "serve.toml"
    fid = f"t{free_port()}"
    cfg.write_text(f"formation_id = '{fid}'\n[security]\nevent_log = '{log}'\n[status]\ninterval_s = 1.0\n")
    ep = endpoint(free_port())
    gcs, port = start_gcs("--config", str(cfg), "--listen", "127.0.0.1:0", "--no-forward", "--no-tlog",
                          "--zenoh-listen", ep, *extra)
    procs.append(gcs)
    fleet, _, _ = start_fleet("--count", "5", "--base-port", "0", "--out", f"127.0.0.1:{port}")
    procs.append(fleet)
    gcs.wait_line(STARTED, 30.0)
    return gcs, log, fid, ep


def gcs_cmd(*args: str, timeout: float = 30.0) -> tuple[int, str, str]:
    """``python -m gcs.bus_cli ARGS`` to its end: (exit code, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "gcs.bus_cli", *args], cwd=REPO, env=env(),
                       capture_output=True, text=True, timeout=timeout)
    return p.returncode, p.stdout.strip(), p.stderr.strip()


def events(log: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in log.read_text().splitlines()]


def test_explicit_set_topology_through_the_service_is_applied_as_sent(tmp_path: Path,
                                                                      procs: list[Proc]) -> None:
    """The README's ``gcs cmd set-topology --edges 2-3,3-4,4-5 --pinned 2``: the service applies that
    graph (a set_topology decision; its graph is the one sent once every follower is in it -- on a
    loaded machine a stall may have some of them out for a few seconds), the tool exits 0."""
    _, log, fid, ep = serve(tmp_path, procs)
    rc, out, err = gcs_cmd("cmd", "set-topology", "--edges", "2-3,3-4,4-5", "--pinned", "2",
                           "--name", "chain", "--formation", fid, "--connect", ep, "--timeout", "10")
    assert rc == 0, (out, err)
    assert out.startswith("ok: set_topology"), out
    def as_sent() -> dict[str, Any] | None:
        evs = events(log)
        k = next((i for i, e in enumerate(evs) if e["kind"] == "set_topology"), None)
        if k is None:
            return None
        assert "'chain'" in evs[k]["reason"], evs[k]
        return next((e for e in evs[k:] if e.get("after") and not e["after"]["lost"]
                     and not e["after"]["isolated"]), None)

    applied = wait_until(as_sent, 30.0, "the sent graph applied with every follower in it")
    assert len([e for e in events(log) if e["kind"] == "set_topology"]) == 1
    after = applied["after"]
    assert sorted(map(sorted, after["edges"])) == [[2, 3], [3, 4], [4, 5]], applied
    assert after["pinned"] == [2], applied
