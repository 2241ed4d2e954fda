"""A loopback fleet for an in-process service: ``vehicle-sim`` as a subprocess streaming to the service.

Used by ``gcs demo`` (and ``gcs compare``): the service binds its MAVLink port first (port 0: an
ephemeral one), then the fleet starts with ``--out`` pointing at it, so runs never collide on fixed
ports. The fleet is stopped with SIGINT (then SIGKILL after ``stop_timeout_s``) in ``finally``.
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

from gcs.service.runner import LiveService

__all__ = ["REPO_ROOT", "fly_with_fleet"]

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
        with (workdir / "fleet.log").open("wb") as log:
            fleet = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "vehicle_sim.cli", *fleet_args(port),
                stdout=log, stderr=asyncio.subprocess.STDOUT, env=env)
        if during is not None:
            script = asyncio.create_task(during(service))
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
