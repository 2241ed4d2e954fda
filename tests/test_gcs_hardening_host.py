"""The ground station against a broken host and a hostile forwarding port (issue 14, items 5 and 6).

A full disk is a writer that raises ``OSError(ENOSPC)`` (injected, the disk is never filled); a stdout
nobody reads is a real pipe nobody reads; the forwarding port is a real loopback socket (port 0).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from gcs.control import topology as topo
from gcs.eventlog import EventLog
from gcs.links.fleet_link import FleetLink
from gcs.serve_cli import write_report
from gcs.service.output import LineOutput
from gcs.service.recorder import RunRecorder
from protocol.link import Encoder
from protocol.mavlink import make_codec
from protocol.mavlink import mavlink2 as ml
from protocol.messages import EventMsg

LOOP = "127.0.0.1"


def _enospc(*_: Any, **__: Any) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class _FullDisk:
    """A file whose every write, flush and close fails as on a full disk."""

    write = flush = close = staticmethod(_enospc)

    def __enter__(self) -> _FullDisk:
        return self

    def __exit__(self, *_: Any) -> None:
        _enospc()


def _event(i: int = 0) -> EventMsg:
    return EventMsg(t_s=float(i), unix_time_s=1.8e9, kind="service_started", reason="x", epoch=0)


# ------------------------------------------------------------------------------------ storage
def test_a_full_tlog_disk_stops_the_tlog_with_one_event_and_the_link_goes_on(tmp_path: Path) -> None:
    """Row: the tlog's disk fills mid-flight (ENOSPC unhandled: exit 1, all LOITER)."""
    events: list[tuple[str, dict[str, Any]]] = []
    link = FleetLink([1, 2], tlog_path=tmp_path / "t.tlog", clock=lambda: 0.0, wall_clock=lambda: 1.8e9)

    async def run() -> None:
        await link.open()
        try:
            link.on_event = lambda kind, reason, sysid, detail: events.append((kind, detail))
            assert link._tlog.writer is not None
            link._tlog.writer.write = _enospc  # type: ignore[method-assign]
            enc = Encoder(make_codec(1, 1))
            for k in range(50):
                link._handle_fleet(enc.encode(ml.MAVLink_heartbeat_message(1, 3, 129, 15, 4, 3)),
                                   (LOOP, 30001), 0.01 * k)
                assert link.send_setpoint(1, k, 0, (0.0, 0.0, -100.0), (30.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        finally:
            link.close()

    asyncio.run(run())
    assert link.counters.rx_messages == 50 and link.counters.tx_messages == 50
    assert link.counters.tlog_errors == 1
    assert [k for k, _ in events] == ["storage_error"] and events[0][1]["what"] == "tlog"


def test_a_full_event_log_disk_raises_per_write_reports_once_and_closes_quietly(tmp_path: Path) -> None:
    """Row: the event log's disk full (shutdown raised: traceback, exit 1, no --report)."""
    log = EventLog(tmp_path / "events.jsonl")
    log.write(_event())
    seen: list[BaseException] = []
    log.on_error = seen.append
    log._file = _FullDisk()  # type: ignore[assignment]
    for i in range(3):
        with pytest.raises(OSError):
            log.write(_event(i))  # the bus counts each one
    assert len(seen) == 1 and log.errors == 3
    log.close()  # the last flush fails too: counted, never raised
    assert log.errors == 4 and log.closed


def test_the_event_log_on_dev_full_is_a_real_enospc(tmp_path: Path) -> None:
    if not Path("/dev/full").exists():
        pytest.fail("/dev/full is missing on this host")
    log = EventLog("/dev/full")
    with pytest.raises(OSError) as exc:
        log.write(_event())
    assert exc.value.errno == errno.ENOSPC
    log.close()


def test_a_report_on_a_full_disk_leaves_no_torn_file(tmp_path: Path) -> None:
    target = tmp_path / "report.json"
    with pytest.raises(OSError):
        write_report(target, {"ticks": 1}, opener=lambda *a, **k: _FullDisk())
    assert not target.exists() and not (tmp_path / "report.json.tmp").exists()
    write_report(target, {"ticks": 1})
    assert target.read_text().startswith("{")


# ---------------------------------------------------------------------------------- output
def test_say_never_blocks_on_a_pipe_nobody_reads() -> None:
    """Row: nobody reads stdout (a full 64 kB pipe: one tick 10.6 s late). 20,000 status-sized lines
    into a pipe nobody reads: every say returns at once, the excess is dropped and counted, close
    gives up after its timeout."""
    r, w = os.pipe()
    os.set_blocking(w, False)
    with contextlib.suppress(BlockingIOError):
        while True:  # the pipe is full before the first line: nobody has read it for a while
            os.write(w, b"x" * 4096)
    os.set_blocking(w, True)
    stream = os.fdopen(w, "w")
    out = LineOutput(stream, max_lines=100)
    worst = 0.0
    done = threading.Event()

    def flood() -> None:
        nonlocal worst
        for i in range(20_000):
            t0 = time.perf_counter()
            out.say(f"gcs t={i:.1f}s: 5/5 vehicles up, worst error 0.14 m (sysid 1), ACE 0.02, tick lateness "
                    "p99 1.7 ms, late 1/214")
            worst = max(worst, time.perf_counter() - t0)
        done.set()

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    assert done.wait(10.0), "say() blocked on a full pipe"
    t0 = time.monotonic()
    assert out.close(timeout_s=0.5) is False, (out.written, out.write_errors, out.dropped)
    assert time.monotonic() - t0 < 2.0
    assert out.dropped > 15_000 and worst < 0.05, (out.dropped, worst)
    os.close(r)  # the writer thread gets EPIPE for what is left, then ends (closed and drained)
    out._thread.join(5.0)
    assert not out._thread.is_alive() and out.write_errors >= 1
    stream.close()


def test_say_writes_every_line_when_the_reader_keeps_up(tmp_path: Path) -> None:
    f = (tmp_path / "out.txt").open("w")
    out = LineOutput(f)
    for i in range(500):
        out.say(f"line {i}")
    assert out.close(timeout_s=5.0) is True
    f.close()
    assert (tmp_path / "out.txt").read_text().splitlines() == [f"line {i}" for i in range(500)]
    assert out.dropped == 0


# ------------------------------------------------------------------------------ forwarding port
class _Sock(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.got: list[bytes] = []

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.got.append(data)


async def _udp() -> tuple[asyncio.DatagramTransport, _Sock, tuple[str, int]]:
    loop = asyncio.get_running_loop()
    tr, pr = await loop.create_datagram_endpoint(_Sock, local_addr=(LOOP, 0))
    return tr, pr, tr.get_extra_info("sockname")[:2]


@pytest.mark.parametrize("read_only", [False, True])
def test_the_forwarding_mirror_stays_on_its_tools_and_tool_commands_are_events(read_only: bool) -> None:
    """Row: one datagram to the forwarding socket from any local sender moved the mirror to it, and a
    tool's PARAM_SET to every vehicle left no event."""
    events: list[tuple[str, int | None, dict[str, Any]]] = []

    async def run() -> tuple[_Sock, _Sock, _Sock, _Sock, FleetLink]:
        t_tool, tool, tool_addr = await _udp()
        t_tool2, tool2, tool2_addr = await _udp()
        t_att, att, _ = await _udp()
        t_veh, veh, _ = await _udp()
        link = FleetLink([1, 2], listen=(LOOP, 0), forward=[tool_addr, tool2_addr], read_only=read_only,
                         tool_event_period_s=5.0)
        await link.open()
        link.on_event = lambda kind, reason, sysid, detail: events.append((kind, sysid, detail))
        serve = asyncio.create_task(link.serve())
        try:
            tool_port = link.tool_local_addr
            assert tool_port is not None
            enc_v = Encoder(make_codec(1, 1))
            enc_t = Encoder(make_codec(255, 190))
            t_veh.sendto(enc_v.encode(ml.MAVLink_heartbeat_message(1, 3, 129, 15, 4, 3)), link.local_addr)
            await asyncio.sleep(0.2)
            t_att.sendto(b"\xfd\x00", tool_port)  # any local sender, one datagram
            t_att.sendto(enc_t.encode(ml.MAVLink_param_set_message(0, 0, b"SIM_LINK_CUT_S", 600.0, 9)),
                         tool_port)
            await asyncio.sleep(0.2)
            for k in range(20):
                t_veh.sendto(enc_v.encode(ml.MAVLink_local_position_ned_message(k, 0, 0, -100, 30, 0, 0)),
                             link.local_addr)
                await asyncio.sleep(0.005)
            for k in range(30):  # the tool keeps commanding: one event per period, not one each
                cmd = ml.MAVLink_command_long_message(1, 1, 400 + k % 2, 0, 1, 0, 0, 0, 0, 0, 0)
                t_tool.sendto(enc_t.encode(cmd), tool_port)
            await asyncio.sleep(0.3)
        finally:
            serve.cancel()
            link.close()
            for t in (t_tool, t_tool2, t_att, t_veh):
                t.close()
        return tool, tool2, att, veh, link

    tool, tool2, att, veh, link = asyncio.run(run())
    assert len(tool.got) == 21 and len(tool2.got) == 21  # every mirrored datagram, on both tools
    assert att.got == []  # nothing mirrored to the sender
    cmds = [e for e in events if e[0] == "tool_command"]
    assert len(cmds) == 2, cmds  # one per tool (attacker, configured tool): the first at once
    param = next(d for k, s, d in cmds if d["message"] == "PARAM_SET")
    assert param["param"] == "SIM_LINK_CUT_S" and param["target"] == 0
    ctr = link.counters
    if read_only:
        assert ctr.from_tool == 0 and ctr.from_tool_dropped_read_only == 31 and veh.got == []
    else:
        assert ctr.from_tool == 31 and len(veh.got) == 31


# ------------------------------------------------------------------------------------ run record
def test_the_run_record_is_a_ring_bounded_by_its_byte_budget() -> None:
    """Row: the per-tick run record held ~1.8 GB at 100 vehicles after 2 h (a 360k-tick deque)."""
    import numpy as np

    from gcs.service.formation_loop import TickSnapshot

    budget = 1 << 20
    rec = RunRecorder(100, max_bytes=budget)
    cap = rec.capacity
    assert cap == budget // (8 * (1 + 6 * 100))
    graph = topo.preset("line", 99)
    for k in range(3 * cap + 7):
        e = np.full((100, 2), float(k))
        rec.record(TickSnapshot(0.02 * k, k, (), graph, 0.0, e, False, error_ne_m=e,
                                pos_ne_m=e, slot_ne_m=e))
    a = rec.arrays()
    assert len(rec) == cap and a["t"].shape == (cap,) and rec.nbytes <= budget
    assert a["error"][0, 0, 0] == 2 * cap + 7 and a["error"][-1, 0, 0] == 3 * cap + 6  # oldest first
    assert np.all(np.diff(a["t"]) > 0)
    assert rec.ace(list(range(1, 101)))["ace"] > 0
