"""Helpers of the Zenoh tests: free ports, an asyncio loop with a 50 Hz tick in a thread, the
third-party subscriber subprocess (tests/zenoh_probe.py), and ``gcs router`` as a subprocess.

Every endpoint is ``tcp/127.0.0.1:<free port>``; multicast scouting is off everywhere; waits poll
a condition with a deadline; every process and thread is stopped by its owner.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
PROBE = REPO / "tests" / "zenoh_probe.py"


def free_port() -> int:
    """A TCP port that was free a moment ago (bind 127.0.0.1:0, read it, close)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def wait_until(pred: Callable[[], Any], timeout: float, what: str, step: float = 0.02) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(step)


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}


class LoopThread:
    """An asyncio loop in a thread with a 50 Hz tick that records its worst lateness (s)."""

    def __init__(self, tick_hz: float = 50.0) -> None:
        self.loop = asyncio.new_event_loop()
        self.period = 1.0 / tick_hz
        self.ticks = 0
        self.max_late_s = 0.0
        self.thread_id: int | None = None
        self._thread = threading.Thread(target=self._main, name="test-loop", daemon=True)
        self._task: asyncio.Task[None] | None = None

    def _main(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.thread_id = threading.get_ident()
        self._task = self.loop.create_task(self._tick())
        self.loop.run_forever()
        self.loop.close()

    async def _tick(self) -> None:
        nxt = time.monotonic() + self.period
        while True:
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
            self.max_late_s = max(self.max_late_s, time.monotonic() - nxt)
            self.ticks += 1
            nxt += self.period

    def __enter__(self) -> LoopThread:
        self._thread.start()
        wait_until(lambda: self.ticks > 0, 5, "the loop to tick")
        return self

    def call(self, fn: Callable[[], Any], timeout: float = 5.0) -> Any:
        """Run ``fn`` on the loop thread and return its result."""
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()

        def run() -> None:
            try:
                fut.set_result(fn())
            except BaseException as exc:
                fut.set_exception(exc)

        self.loop.call_soon_threadsafe(run)
        return fut.result(timeout)

    async def _cancel_tick(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(self._cancel_tick(), self.loop).result(5)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5)


def usrpwd(role: str = "watch", directory: Path | None = None) -> str:
    """``user:password`` of ``role`` from the credentials a service created (default: the test
    session's $XDG_CONFIG_HOME/frftc, see conftest), read as plain JSON like a third-party tool would."""
    base = directory if directory is not None else Path(os.environ["XDG_CONFIG_HOME"]) / "frftc"
    users = json.loads((base / "zenoh-credentials.json").read_text())["users"]
    return f"{role}:{users[role]}"


class Probe:
    """tests/zenoh_probe.py in a subprocess; ``lines`` are its decoded JSON lines. ``usrpwd``: the
    zenoh credentials of a service that requires them (:func:`usrpwd`)."""

    def __init__(self, ep: str, key: str, mode: str = "client", usrpwd: str | None = None) -> None:
        auth = ["--usrpwd", usrpwd] if usrpwd else []
        self.proc = subprocess.Popen(
            [sys.executable, str(PROBE), ep, key, "--mode", mode, *auth], cwd=REPO, env=env(),
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[dict[str, Any]] = []
        self.ready = threading.Event()
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            raw = raw.strip()
            if raw == "ready":
                self.ready.set()
            elif raw:
                with self._lock:
                    self.lines.append(json.loads(raw))

    def wait_ready(self, timeout: float = 15.0) -> Probe:
        if not self.ready.wait(timeout):
            self.stop()
            raise AssertionError(f"probe not ready: {self.stderr()}")
        return self

    def samples(self, schema: str | None = None) -> list[dict[str, Any]]:
        with self._lock:
            items = [x for x in self.lines if "key" in x]
        return [x for x in items if schema is None or x["schema"] == schema]

    def stderr(self) -> str:
        if self.proc.poll() is None or self.proc.stderr is None:
            return ""
        return self.proc.stderr.read()

    def stop(self, timeout: float = 10.0) -> dict[str, Any]:
        """SIGINT, wait for the exit; the final ``end`` line."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
            raise AssertionError("probe did not exit on SIGINT") from None
        self._reader.join(5)
        with self._lock:
            ends = [x for x in self.lines if x.get("end")]
        return ends[-1] if ends else {}


class Router:
    """``python -m gcs.bus_cli router --listen tcp/127.0.0.1:PORT [ARGS]`` as a subprocess (with the
    session's credentials unless ``--no-auth`` is among ``args``)."""

    def __init__(self, port: int, *args: str) -> None:
        self.port = port
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.bus_cli", "router", "--listen", endpoint(port), *args], cwd=REPO,
            env=env(),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        self.ready_line = self.proc.stdout.readline().strip()
        if not self.ready_line.startswith("gcs router: ready"):
            self.proc.kill()
            err = self.proc.stderr.read() if self.proc.stderr is not None else ""
            raise AssertionError(f"router did not start: {self.ready_line!r} {err}")

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.proc.wait(timeout)
