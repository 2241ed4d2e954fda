"""A minimal service-shaped process for the shutdown test: an asyncio loop with a 50 Hz tick that
publishes state through a :class:`gcs.bus.Bus` (live queryables on ``cmd/**`` and ``config``)
and answers commands; SIGINT/SIGTERM stop the loop, ``finally`` closes the bus, exit 0.

``python tests/bus_service_process.py FORMATION LISTEN_ENDPOINT`` prints ``ready`` once the bus is
connected, ``closed in X s`` after ``Bus.close()`` returned.

Measured with eclipse-zenoh 1.10: a callback subscriber or queryable declared from the MAIN thread
and still alive at interpreter exit hangs the exit (zenoh's callback threads are non-daemon); the
bus declares its queryables from its daemon session thread, so even a bus nobody closed does not
hang the exit. The bus still undeclares and closes everything, in order, in ``close()``.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs.bus import Bus
from protocol.messages import Command, CommandReply, ConfigMsg, StateMsg

#: Held at module level, as a long-lived service object would be: it is still alive when the
#: interpreter exits, so a session that close() did not shut down would hang the exit.
BUSES: list[Bus] = []


async def main(formation_id: str, listen: str) -> int:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    bus = Bus(formation_id, listen=[listen])
    BUSES.append(bus)

    def on_command(cmd: Command) -> CommandReply:
        return CommandReply.success(cmd.cmd, pid=__import__("os").getpid())

    try:
        bus.start(loop, on_command)
        bus.set_config(ConfigMsg(config={"formation_id": formation_id}))
        announced = False
        t0 = time.monotonic()
        while not stop.is_set():
            t = time.monotonic() - t0
            bus.publish_state(StateMsg(
                formation_id=formation_id, sysid=1, role="leader", t_s=t, unix_time_s=time.time(),
                mode="GUIDED", armed=True, status="ACTIVE", link_up=True, link_age_s=0.0,
                pos_ned_m=(0.0, 0.0, -100.0), vel_ned_mps=(0.0, 0.0, 0.0), slot_ned_m=(0.0, 0.0),
                error_m=(0.0, 0.0)))
            if not announced and bus.status().connected:
                print("ready", flush=True)
                announced = True
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 0.02)
    finally:
        t_close = time.monotonic()
        bus.close()
        print(f"closed in {time.monotonic() - t_close:.3f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(asyncio.run(main(sys.argv[1], sys.argv[2])))
