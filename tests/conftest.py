"""Shared loopback fixtures: a fleet in-process (thread) or as a subprocess, and a MAVLink client.

Everything binds 127.0.0.1 with ephemeral ports (port 0, read back), so tests run in parallel;
waits are on conditions with timeouts; every thread/process is stopped in teardown.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from protocol.link import DatagramParser, Encoder
from protocol.mavlink import make_codec
from protocol.mavlink import mavlink2 as ml

REPO = Path(__file__).resolve().parent.parent
LOOPBACK = "127.0.0.1"
STARTUP_RE = re.compile(r"^vehicle (\d+): sysid (\d+) udp ([\d.]+):(\d+) -> (.*)$")
CONTROL_RE = re.compile(r"^control: udp ([\d.]+):(\d+)$")
#: ``make test`` (and so CI) sets FRFTC_REQUIRE_INTEROP=1: a missing interop tool is then a failure
#: naming it, not a skip that would let the suite pass without running the interop tests.
REQUIRE_INTEROP_ENV = "FRFTC_REQUIRE_INTEROP"


#: Test modules that run a whole live set-up (fleets, gcs serve, routers, proxies as processes) and
#: judge it by timing: under ``pytest -n 2 --dist loadgroup`` (make test) they share one worker, so
#: two of them never compete for the machine's two cores with each other.
LIVE_MODULE_PREFIX = "test_live_"


@pytest.fixture(autouse=True, scope="session")
def _credentials_in_a_temporary_config_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """The command plane's credentials (gcs.bus.auth, created by a service's first start under
    $XDG_CONFIG_HOME/frftc) land in a directory of this test session, never in the user's; the
    processes the tests start inherit it."""
    old = os.environ.get("XDG_CONFIG_HOME")
    os.environ["XDG_CONFIG_HOME"] = str(tmp_path_factory.mktemp("xdg-config"))
    yield
    if old is None:
        os.environ.pop("XDG_CONFIG_HOME", None)
    else:
        os.environ["XDG_CONFIG_HOME"] = old


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name.startswith(LIVE_MODULE_PREFIX):
            item.add_marker(pytest.mark.xdist_group("live"))


def require_tool(missing: str) -> None:
    """Skip (or, with FRFTC_REQUIRE_INTEROP=1, fail) when ``missing`` names a missing tool."""
    if not missing:
        return
    if os.environ.get(REQUIRE_INTEROP_ENV, "") not in ("", "0"):
        pytest.fail(f"{missing} [{REQUIRE_INTEROP_ENV}=1: interop tools are required]", pytrace=False)
    pytest.skip(missing)


class MavClient:
    """A GCS-side MAVLink 2 client: a plain UDP socket on 127.0.0.1:0 plus a pymavlink codec.

    A background thread receives and records ``(local_monotonic_time, msg)`` for every well-formed
    MAVLink 2 message (:class:`protocol.link.DatagramParser`; each message also gets ``src_addr``, the
    address its datagram came from); tests wait on predicates with timeouts. ``signing_key`` signs
    what the client sends.
    """

    def __init__(self, port: int, sysid: int = 255, compid: int = 190,
                 signing_key: bytes | None = None, maxlen: int = 200_000) -> None:
        self.target: tuple[str, int] = (LOOPBACK, port)
        self.sysid = sysid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.1)
        self.tx = make_codec(sysid, compid, signing_key=signing_key)
        self.encoder = Encoder(self.tx)
        self.parser = DatagramParser(make_codec(sysid, compid))
        self.log: deque[tuple[float, Any]] = deque(maxlen=maxlen)
        self.cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._recv_loop, name=f"mavclient-{port}", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def _recv_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            msgs = self.parser.parse(data)
            if msgs:
                with self.cond:
                    for m in msgs:
                        m.src_addr = addr
                        self.log.append((now, m))
                    self.cond.notify_all()

    def send(self, msg: Any, addr: tuple[str, int] | None = None) -> None:
        self.sock.sendto(self.encoder.encode(msg), addr or self.target)

    def send_raw(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        self.sock.sendto(data, addr or self.target)

    def heartbeat(self) -> None:
        self.send(ml.MAVLink_heartbeat_message(ml.MAV_TYPE_GCS, ml.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def command_long(self, target: int, command: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.send(ml.MAVLink_command_long_message(target, 1, command, 0, *p))

    def set_param(self, target: int, name: str, value: float,
                  ptype: int = ml.MAV_PARAM_TYPE_REAL32) -> None:
        self.send(ml.MAVLink_param_set_message(target, 1, name.encode(), float(value), ptype))

    def set_interval(self, target: int, msgid: int, hz: float) -> None:
        self.command_long(target, ml.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 1e6 / hz if hz > 0 else -1)

    def messages(self, mtype: str | None = None, since: float = 0.0,
                 src: int | None = None) -> list[tuple[float, Any]]:
        with self.cond:
            items = list(self.log)
        return [(t, m) for t, m in items if t >= since and (mtype is None or m.get_type() == mtype)
                and (src is None or m.get_srcSystem() == src)]

    def wait_for(self, pred: Callable[[Any], bool] | str, timeout: float = 5.0,
                 since: float | None = None) -> tuple[float, Any]:
        """First message received after ``since`` (default: now) matching ``pred``.

        AssertionError on timeout.
        """
        if isinstance(pred, str):
            name = pred

            def pred(m: Any, _n: str = name) -> bool:
                return bool(m.get_type() == _n)

        start = time.monotonic() if since is None else since
        deadline = time.monotonic() + timeout
        seen = 0
        with self.cond:
            while True:
                items = list(self.log)
                for t, m in items[seen:] if len(items) >= seen else items:
                    if t >= start and pred(m):
                        return t, m
                seen = len(items)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"no matching message within {timeout} s")
                self.cond.wait(min(remaining, 0.2))

    def request(self, msg: Any, pred: Callable[[Any], bool] | str, timeout: float = 3.0,
                retries: int = 3) -> Any:
        """Send ``msg`` and wait for a reply; resend a few times (UDP)."""
        last: AssertionError | None = None
        for _ in range(retries):
            t0 = time.monotonic()
            self.send(msg)
            try:
                return self.wait_for(pred, timeout=timeout / retries, since=t0)[1]
            except AssertionError as exc:
                last = exc
        raise AssertionError(f"no reply to {msg.get_type()}: {last}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def ack_for(command: int) -> Callable[[Any], bool]:
    return lambda m: m.get_type() == "COMMAND_ACK" and m.command == command


class FleetThread:
    """A :class:`vehicle_sim.fleet.Fleet` running in its own thread and event loop (ephemeral ports).

    An exception that ends the fleet's loop is re-raised in the test: at start-up by :meth:`start`,
    later by :meth:`call`, :meth:`check` and :meth:`stop` (the fixture's teardown). The fixture also
    asserts, per vehicle, that no message handler and no physics/telemetry step raised (the link
    counts and survives such exceptions, so only its counters show them); a test that injects
    failures on purpose declares how many with :meth:`expect_errors`.
    """

    def __init__(self, signing_key: bytes | None = None, **overrides: Any) -> None:
        from vehicle_sim.config import build_config
        from vehicle_sim.fleet import Fleet

        raw: dict[str, Any] = {"count": 1, "base_port": 0, "outs": []}
        raw.update(overrides)
        self.config = build_config(raw)
        self.fleet = Fleet(self.config, signing_key=signing_key)
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.stats: Any = None
        self.expected_handler_errors: dict[int, int] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=self._main, name="fleet", daemon=True)

    def _main(self) -> None:
        try:
            self.stats = asyncio.run(self.fleet.run(on_ready=self._on_ready))
        except BaseException as exc:  # re-raised in the test thread (start, call, check, stop)
            self._error = exc
            self._ready.set()

    def _on_ready(self, fleet: Any) -> None:
        self._loop = asyncio.get_running_loop()
        self._ready.set()

    def start(self, timeout: float = 10.0) -> FleetThread:
        self._thread.start()
        assert self._ready.wait(timeout), f"fleet did not start within {timeout} s"
        self.check()
        return self

    def check(self) -> None:
        """Re-raise the exception that ended the fleet's loop, if any."""
        if self._error is not None:
            raise RuntimeError(f"the fleet thread failed: {self._error!r}") from self._error

    def expect_errors(self, sysid: int, handler_errors: int) -> None:
        """This test makes vehicle ``sysid``'s message handlers raise ``handler_errors`` times."""
        self.expected_handler_errors[sysid] = handler_errors

    def error_counts(self) -> dict[int, tuple[int, int]]:
        """(handler_errors, step_errors) per sysid."""
        return {lk.sysid: (lk.stats.handler_errors, lk.stats.step_errors) for lk in self.fleet.links}

    def assert_no_errors(self) -> None:
        bad = {sysid: counts for sysid, counts in self.error_counts().items()
               if counts != (self.expected_handler_errors.get(sysid, 0), 0)}
        assert not bad, (f"vehicle link errors (sysid: (handler_errors, step_errors)) {bad}; expected "
                         f"handler errors {self.expected_handler_errors or 'none'}; see the log")

    @property
    def ports(self) -> list[int]:
        return list(self.fleet.ports)

    def call(self, fn: Callable[[], Any], timeout: float = 5.0) -> Any:
        """Run ``fn`` on the fleet's event loop thread and return its result."""
        self.check()
        assert self._loop is not None
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()

        def _run() -> None:
            try:
                fut.set_result(fn())
            except BaseException as exc:
                fut.set_exception(exc)

        self._loop.call_soon_threadsafe(_run)
        try:
            return fut.result(timeout)
        except concurrent.futures.TimeoutError:
            self.check()  # the loop died meanwhile: its error, not a timeout
            raise

    def stop(self, timeout: float = 10.0) -> Any:
        self.fleet.request_stop()
        self._thread.join(timeout)
        assert not self._thread.is_alive(), "fleet thread did not stop"
        self.check()
        return self.stats

    def __enter__(self) -> FleetThread:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        if self._thread.is_alive():
            self.stop()


@pytest.fixture
def fleet_factory() -> Iterator[Callable[..., FleetThread]]:
    """Start in-process fleets; teardown stops each, re-raises a fleet-loop error and asserts that no
    handler or step raised (beyond what the test declared with ``expect_errors``)."""
    started: list[FleetThread] = []

    def _make(signing_key: bytes | None = None, **overrides: Any) -> FleetThread:
        ft = FleetThread(signing_key=signing_key, **overrides).start()
        started.append(ft)
        return ft

    yield _make
    failures: list[BaseException] = []
    for ft in started:
        try:
            if ft._thread.is_alive():
                ft.stop()
            ft.check()
            ft.assert_no_errors()
        except BaseException as exc:  # stop every fleet before reporting the first failure
            failures.append(exc)
    if failures:
        raise failures[0]


@pytest.fixture
def client_factory() -> Iterator[Callable[..., MavClient]]:
    clients: list[MavClient] = []

    def _make(port: int, **kw: Any) -> MavClient:
        c = MavClient(port, **kw)
        clients.append(c)
        return c

    yield _make
    for c in clients:
        c.close()


class _PipeReader:
    """Reads a text pipe on a daemon thread: never blocks the test, never fills the pipe."""

    def __init__(self, pipe: Any, name: str) -> None:
        self.lines: list[str] = []
        self.queue: queue.Queue[str | None] = queue.Queue()  # None: end of file
        self._pipe = pipe
        self._thread = threading.Thread(target=self._read, name=name, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            for line in self._pipe:
                self.lines.append(line)
                self.queue.put(line)
        except (OSError, ValueError):  # closed under us by kill()
            pass
        finally:
            self.queue.put(None)

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)

    def text(self, start: int = 0) -> str:
        return "".join(self.lines[start:])


class FleetProcess:
    """``python -m vehicle_sim.cli ...`` as a subprocess; start-up lines parsed for the ports.

    stdout and stderr are read by threads, so the start-up wait honours its deadline even when the
    process prints nothing, and a process that fails to start is reported with its exit code and
    its own stderr.
    """

    def __init__(self, args: list[str], timeout: float = 20.0, program: list[str] | None = None) -> None:
        """``program`` replaces ``python -m vehicle_sim.cli`` (the fixture's own tests)."""
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        env.setdefault("PYTHONUNBUFFERED", "1")
        self.args = args
        self.proc = subprocess.Popen(
            [*(program or [sys.executable, "-m", "vehicle_sim.cli"]), *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env,
        )
        assert self.proc.stdout is not None and self.proc.stderr is not None
        self._out = _PipeReader(self.proc.stdout, "fleet-stdout")
        self._err = _PipeReader(self.proc.stderr, "fleet-stderr")
        self.ports: dict[int, int] = {}
        self.control_port: int | None = None
        self.lines: list[str] = []
        if self._wait_ready(timeout):
            return
        self.kill()
        why = (f"exited with code {self.proc.returncode}" if self.proc.returncode is not None
               and self.proc.returncode >= 0 else f"not ready within {timeout} s (killed)")
        raise AssertionError(f"fleet process {args} did not start: {why}\nstdout: {self.lines}\n"
                             f"stderr:\n{self.stderr_text()}")

    def _wait_ready(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                line = self._out.queue.get(timeout=remaining)
            except queue.Empty:
                return False
            if line is None:  # stdout closed: the process is gone
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.proc.wait(5)
                return False
            line = line.rstrip("\n")
            self.lines.append(line)
            if (m := STARTUP_RE.match(line)) is not None:
                self.ports[int(m.group(2))] = int(m.group(4))
            elif (m := CONTROL_RE.match(line)) is not None:
                self.control_port = int(m.group(2))
            elif line.startswith("fleet ready"):
                return True
        return False

    def stderr_text(self) -> str:
        """Everything the process wrote to stderr so far (all of it once it has exited)."""
        if self.proc.poll() is not None:
            self._err.join(5)
        return self._err.text()

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def wait(self, timeout: float) -> tuple[int, str, str]:
        """Exit code, stdout after the start-up lines, and all of stderr."""
        rc = self.proc.wait(timeout)
        self._out.join(5)
        self._err.join(5)
        return rc, self._out.text(len(self.lines)), self._err.text()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(5)
        # the readers hit end of file once the process is gone; then the pipes can be closed
        self._out.join(5)
        self._err.join(5)
        for f in (self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()


@pytest.fixture
def fleet_process_factory() -> Iterator[Callable[..., FleetProcess]]:
    procs: list[FleetProcess] = []

    def _make(*args: str) -> FleetProcess:
        p = FleetProcess(list(args))
        procs.append(p)
        return p

    yield _make
    for p in procs:
        p.kill()


def control(port: int, line: str, timeout: float = 2.0) -> str:
    """One command to a fleet's loopback text control port."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        s.settimeout(timeout)
        s.sendto(line.encode(), (LOOPBACK, port))
        data, _ = s.recvfrom(65535)
        return data.decode()
