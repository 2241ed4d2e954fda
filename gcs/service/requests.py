"""Request/response over the fleet link: commands with COMMAND_ACK, parameters with PARAM_VALUE.

UDP loses datagrams, so every request is resent until its answer arrives (as MAVProxy and QGC do):
:class:`MessageWaiter` resolves a future when a matching message from the vehicle arrives (fed by
:attr:`gcs.links.FleetLink.on_message`), and the helpers below resend on a timeout.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import Any

from gcs.links.fleet_link import FleetLink
from protocol.mavlink import mavlink2

__all__ = ["MessageWaiter", "RequestError", "arm", "set_message_interval", "set_mode", "set_param"]

Pred = Callable[[Any], bool]

_CUSTOM_MODE_ENABLED = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class RequestError(RuntimeError):
    """A request the vehicle refused or never answered."""


class MessageWaiter:
    """Futures waiting for a message from a given sysid that satisfies a predicate."""

    def __init__(self) -> None:
        self._waiting: list[tuple[int, Pred, asyncio.Future[Any]]] = []

    def feed(self, sysid: int, msg: Any, t_s: float) -> None:
        if not self._waiting:
            return
        keep = []
        for sid, pred, fut in self._waiting:
            if fut.done():
                continue
            if sid == sysid and pred(msg):
                fut.set_result(msg)
            else:
                keep.append((sid, pred, fut))
        self._waiting = keep

    async def wait(self, sysid: int, pred: Pred, timeout_s: float) -> Any | None:
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._waiting.append((sysid, pred, fut))
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            return None
        finally:
            if not fut.done():
                fut.cancel()


async def _command(link: FleetLink, waiter: MessageWaiter, sysid: int, command: int, params: list[float],
                   *, timeout_s: float, retries: int) -> int:
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    for attempt in range(retries):
        msg = mavlink2.MAVLink_command_long_message(sysid, 1, command, attempt, *p)
        link.send(sysid, msg)
        ack = await waiter.wait(sysid, lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                                timeout_s)
        if ack is not None:
            return int(ack.result)
    raise RequestError(f"vehicle {sysid}: no COMMAND_ACK for command {command} after {retries} tries")


async def set_mode(link: FleetLink, waiter: MessageWaiter, sysid: int, mode: int, *,
                   timeout_s: float = 0.3, retries: int = 5) -> None:
    """MAV_CMD_DO_SET_MODE with an ArduPlane custom mode; RequestError unless ACCEPTED."""
    result = await _command(link, waiter, sysid, mavlink2.MAV_CMD_DO_SET_MODE,
                            [_CUSTOM_MODE_ENABLED, float(mode)], timeout_s=timeout_s, retries=retries)
    if result != mavlink2.MAV_RESULT_ACCEPTED:
        raise RequestError(f"vehicle {sysid}: mode {mode} refused (MAV_RESULT {result})")


async def arm(link: FleetLink, waiter: MessageWaiter, sysid: int, *, timeout_s: float = 0.3,
              retries: int = 5) -> None:
    result = await _command(link, waiter, sysid, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [1.0],
                            timeout_s=timeout_s, retries=retries)
    if result != mavlink2.MAV_RESULT_ACCEPTED:
        raise RequestError(f"vehicle {sysid}: arming refused (MAV_RESULT {result})")


async def set_message_interval(link: FleetLink, waiter: MessageWaiter, sysid: int, msgid: int, hz: float,
                               *, timeout_s: float = 0.3, retries: int = 5) -> None:
    result = await _command(link, waiter, sysid, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                            [float(msgid), 1e6 / hz], timeout_s=timeout_s, retries=retries)
    if result != mavlink2.MAV_RESULT_ACCEPTED:
        raise RequestError(f"vehicle {sysid}: interval of message {msgid} refused (MAV_RESULT {result})")


def _param_name(msg: Any) -> str:
    raw = msg.param_id
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]


async def set_param(link: FleetLink, waiter: MessageWaiter, sysid: int, name: str, value: float, *,
                    timeout_s: float = 0.3, retries: int = 5) -> float:
    """PARAM_SET until the PARAM_VALUE echo arrives; the stored value (RequestError if it differs: the
    vehicle refused the value)."""
    if not math.isfinite(value):
        raise RequestError(f"{name}: value must be finite, got {value}")
    for _ in range(retries):
        link.send(sysid, mavlink2.MAVLink_param_set_message(
            sysid, 1, name.encode("ascii"), float(value), mavlink2.MAV_PARAM_TYPE_REAL32))
        echo = await waiter.wait(sysid, lambda m: m.get_type() == "PARAM_VALUE" and _param_name(m) == name,
                                 timeout_s)
        if echo is not None:
            stored = float(echo.param_value)
            if not math.isclose(stored, float(value), rel_tol=1e-6, abs_tol=1e-6):
                raise RequestError(f"vehicle {sysid}: {name} = {value:g} refused (stays {stored:g})")
            return stored
    raise RequestError(f"vehicle {sysid}: no PARAM_VALUE for {name} after {retries} tries")
