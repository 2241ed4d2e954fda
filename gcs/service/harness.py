"""A loopback fleet for an in-process service: ``vehicle-sim`` as a subprocess streaming to the service.

Used by ``gcs demo`` and ``gcs compare``: the service binds its MAVLink port first (port 0: an
ephemeral one), then the fleet starts with ``--out`` pointing at it, so runs never collide on fixed
ports. The fleet's output goes to ``fleet.stdout`` / ``fleet.stderr`` in the work directory; a fleet
that dies under the service ends the run with its last error line instead of a start-up timeout. The
fleet is stopped with SIGINT (then SIGKILL after ``stop_timeout_s``) in ``finally``.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from gcs.service.runner import LiveService, ServiceError

__all__ = ["REPO_ROOT", "fly_with_fleet", "last_line"]

REPO_ROOT = Path(__file__).resolve().parents[2]


async def fly_with_fleet(service: LiveService, fleet_args: Callable[[int], Sequence[str]], workdir: Path,
                         *, during: Callable[[LiveService], Any] | None = None,
                         stop_timeout_s: float = 10.0) -> int:
    """Run ``service`` until it ends, with ``vehicle-sim *fleet_args(port)`` streaming to its port.

    ``during(service)``: a coroutine function started once the fleet runs (a drill script); it is
    cancelled when the service ends. Returns the service's exit code; raises its start-up error."""
    started = asyncio.Event()
    run = asyncio.create_task(service.run(on_ready=lambda _svc: started.set()))
    fleet: asyncio.subprocess.Process | None = None
    script: asyncio.Task[Any] | None = None
    try:
        waiter = asyncio.create_task(started.wait())
        await asyncio.wait({run, waiter}, return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        if run.done():
            return await run  # raises the start-up error
        port = service.link.local_addr[1]
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        with (workdir / "fleet.stdout").open("wb") as fout, (workdir / "fleet.stderr").open("wb") as ferr:
            fleet = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "vehicle_sim.cli", *fleet_args(port), stdout=fout, stderr=ferr, env=env)
        if during is not None:
            script = asyncio.create_task(during(service))
        exited = asyncio.create_task(fleet.wait())
        await asyncio.wait({run, exited}, return_when=asyncio.FIRST_COMPLETED)
        if not run.done():  # the fleet died under the service: say why instead of waiting for a timeout
            reason = last_line(workdir / "fleet.stderr") or f"exit code {fleet.returncode}"
            raise ServiceError(f"the vehicle-sim fleet stopped: {reason}")
        exited.cancel()
        return await run
    finally:
        if script is not None and not script.done():
            script.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await script
        if not run.done():
            run.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await run
        if fleet is not None and fleet.returncode is None:
            fleet.send_signal(signal.SIGINT)
            try:
                await asyncio.wait_for(fleet.wait(), stop_timeout_s)
            except TimeoutError:
                fleet.kill()
                await fleet.wait()


def last_line(path: Path) -> str:
    """The last non-empty line of a text file ("" when it is missing or empty)."""
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""
