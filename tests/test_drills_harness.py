"""The harness's process handling: a process stopped by a stall drill still stops cleanly."""

from __future__ import annotations

import os
import re
import signal
import sys
import time
from pathlib import Path

from gcs.drills.harness import HarnessError, _Proc

_CHILD = ("import signal, sys, time\n"
          "signal.signal(signal.SIGINT, lambda *a: sys.exit(0))\n"
          "print('ready', flush=True)\n"
          "time.sleep(60)\n")


def test_a_stalled_process_gets_sigcont_then_sigint_and_exits_cleanly(tmp_path: Path) -> None:
    p = _Proc("child", [sys.executable, "-c", _CHILD], tmp_path, dict(os.environ))
    assert p.wait_for(re.compile("^ready$"), 20.0)
    p.signal(signal.SIGSTOP)  # what a stall drill does
    t0 = time.monotonic()
    rc = p.stop(timeout_s=5.0)
    assert rc == 0, rc  # its own SIGINT handler ran: not killed
    assert time.monotonic() - t0 < 4.0
    assert (tmp_path / "child.stdout").read_text() == "ready\n"


def test_a_process_that_dies_before_it_is_ready_is_one_clear_error(tmp_path: Path) -> None:
    p = _Proc("child", [sys.executable, "-c", "import sys; sys.exit('bad option --x')"], tmp_path,
              dict(os.environ))
    try:
        p.wait_for(re.compile("ready"), 20.0)
    except HarnessError as exc:
        assert "child stopped before it was ready: bad option --x" in str(exc)
    else:
        raise AssertionError("no HarnessError")
    finally:
        p.stop()
