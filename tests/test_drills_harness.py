"""The harness's process handling: a process stopped by a stall drill still stops cleanly."""

from __future__ import annotations

import math
import os
import re
import signal
import sys
import time
from pathlib import Path

from gcs.drills.procs import HarnessError, Proc

_CHILD = ("import signal, sys, time\n"
          "signal.signal(signal.SIGINT, lambda *a: sys.exit(0))\n"
          "print('ready', flush=True)\n"
          "time.sleep(60)\n")


def test_a_stalled_process_gets_sigcont_then_sigint_and_exits_cleanly(tmp_path: Path) -> None:
    p = Proc("child", [sys.executable, "-c", _CHILD], tmp_path, dict(os.environ))
    assert p.wait_for(re.compile("^ready$"), 20.0)
    p.signal(signal.SIGSTOP)  # what a stall drill does
    t0 = time.monotonic()
    rc = p.stop(timeout_s=5.0)
    assert rc == 0, rc  # its own SIGINT handler ran: not killed
    assert time.monotonic() - t0 < 4.0
    assert (tmp_path / "child.stdout").read_text() == "ready\n"


def test_a_process_that_dies_before_it_is_ready_is_one_clear_error(tmp_path: Path) -> None:
    p = Proc("child", [sys.executable, "-c", "import sys; sys.exit('bad option --x')"], tmp_path,
              dict(os.environ))
    try:
        p.wait_for(re.compile("ready"), 20.0)
    except HarnessError as exc:
        assert "child stopped before it was ready: bad option --x" in str(exc)
    else:
        raise AssertionError("no HarnessError")
    finally:
        p.stop()


def _state(sysid: int, t_s: float, slot: tuple[float, float], age_s: float, status: str = "active") -> bytes:
    import json

    return json.dumps({"sysid": sysid, "t_s": t_s, "slot_ned_m": [slot[0], slot[1], 0.0],
                       "error_m": [0.0, 0.0], "status": status, "link_age_s": age_s}).encode()


def test_a_slot_published_while_the_leader_was_not_heard_is_not_judged() -> None:
    """A fleet stall freezes the published slots (the stale leader plus the offset) while the frames
    the fleet sends on resume are dated inside the stall: such a slot must not be read as an error."""
    from gcs.drills.matrix import load_matrix
    from gcs.drills.observer import Observer

    drill = load_matrix().drills()[0]
    obs = Observer(drill, time.monotonic)
    obs.off_service = 0.0
    for s in drill.sysids:
        obs.off_vehicle[s] = 0.0
        # the vehicle's own frames: 10 m north of its published slot at t = 1 s and t = 2 s
        obs.fwd[s] = [(1.0, 1.0, 10.0, 0.0, 0.0, 0.0), (2.0, 2.0, 10.0, 0.0, 0.0, 0.0)]
    for t_s, leader_age in ((1.0, 0.02), (2.0, 0.5)):  # the leader heard at 1 s, silent 0.5 s at 2 s
        for s in drill.sysids:
            obs.on_state(_state(s, t_s, (0.0, 0.0), 0.02 if s != drill.leader else leader_age))
    out, _ = obs.errors()
    f = drill.followers[0]
    ts, err = out[f]
    assert ts.tolist() == [1.0, 2.0]
    assert err[0] == 10.0  # the leader heard: judged
    assert math.isnan(err[1])  # the leader silent 0.5 s: the slot is not known
    # the virtual leader on (the leader published as lost): the slot is the reference, judged
    obs2 = Observer(drill, time.monotonic)
    obs2.off_service = 0.0
    for s in drill.sysids:
        obs2.off_vehicle[s] = 0.0
        obs2.fwd[s] = list(obs.fwd[s])
        obs2.on_state(_state(s, 2.0, (0.0, 0.0), 0.5 if s == drill.leader else 0.02,
                             "lost" if s == drill.leader else "active"))
    assert obs2.errors()[0][f][1].tolist() == [10.0]
