"""The drill's processes, seen from outside: a subprocess with its stdout kept for pattern waits, the
fleet's UDP control port, the environment the subprocesses run in (I/O)."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import IO

from gcs.service.harness import REPO_ROOT, last_line

__all__ = ["HarnessError", "Proc", "checked", "control", "env", "free_udp_socket"]

STOP_TIMEOUT_S = 10.0


class HarnessError(RuntimeError):
    """The drill could not be flown (a process did not start, an action could not be carried out)."""


class Proc:
    """A subprocess whose stdout is copied line by line to a file and kept for pattern waits."""

    def __init__(self, name: str, argv: list[str], out: Path, env: dict[str, str]) -> None:
        self.name = name
        self.err_path = out / f"{name}.stderr"
        self._err: IO[bytes] = self.err_path.open("wb")
        self._out: IO[str] = (out / f"{name}.stdout").open("w", encoding="utf-8")
        self.lines: list[str] = []
        self._cv = threading.Condition()
        # a session of its own: a terminal's Ctrl-C reaches the harness, which stops it in order
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self._err, env=env,
                                     start_new_session=True, text=True, bufsize=1)
        self.stopped = False
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._out.write(line)
            self._out.flush()
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()
        with self._cv:
            self._cv.notify_all()

    def wait_for(self, pattern: re.Pattern[str], timeout_s: float) -> re.Match[str]:
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._cv:
            while True:
                for line in self.lines[seen:]:
                    m = pattern.search(line)
                    if m:
                        return m
                seen = len(self.lines)
                if self.proc.poll() is not None and not self._reader.is_alive():
                    why = last_line(self.err_path) or f"exit code {self.proc.returncode}"
                    raise HarnessError(f"{self.name} stopped before it was ready: {why}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise HarnessError(f"{self.name} not ready within {timeout_s:g} s "
                                       f"(waiting for {pattern.pattern!r})")
                self._cv.wait(min(left, 0.2))

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, sig)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        """SIGCONT (a stalled process cannot act on SIGINT), SIGINT, then SIGKILL after ``timeout_s``."""
        self.signal(signal.SIGCONT)
        self.signal(signal.SIGINT)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5.0)
        self._reader.join(2.0)
        self._out.close()
        self._err.close()
        return self.proc.returncode




def control(port: int, line: str, timeout_s: float = 2.0) -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.sendto(line.encode(), ("127.0.0.1", port))
        try:
            return s.recv(8192).decode("utf-8", "replace")
        except TimeoutError:
            return f"error no reply from the control port within {timeout_s:g} s"


def env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def free_udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def checked(reply: str, what: str) -> str:
    if not reply.startswith("ok"):
        raise HarnessError(f"{what}: the fleet's control port answered {reply!r}")
    return reply
