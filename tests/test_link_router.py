"""protocol.link.router: the sysid routing rule, the sysid table and the frame de-duplicator."""

from __future__ import annotations

import pytest

from protocol import mavlink as mav
from protocol.link import Deduplicator, Encoder, Route, SysidTable, route_of, target_system_of
from protocol.mavlink import mavlink2 as ml

MERGED = ("127.0.0.1", 14550)
OTHER = ("127.0.0.1", 40000)


def test_route_of() -> None:
    assert route_of(2, 1, fans_out=False) is Route.TARGETED  # for another system
    assert route_of(2, 1, fans_out=True) is Route.TARGETED
    assert route_of(1, 1, fans_out=False) is Route.LOCAL  # for me
    # for me from a fan-out sender: offered to the others too, which drop it as not theirs
    assert route_of(1, 1, fans_out=True) is Route.BROADCAST
    assert route_of(0, 1, fans_out=True) is Route.BROADCAST  # target 0 from a merged-port tool
    assert route_of(None, 1, fans_out=True) is Route.BROADCAST  # no target field (HEARTBEAT)
    assert route_of(0, 1, fans_out=False) is Route.LOCAL  # a per-vehicle client's broadcast stays
    assert route_of(None, 1, fans_out=False) is Route.LOCAL


def test_target_system_of() -> None:
    assert target_system_of(ml.MAVLink_param_request_list_message(7, 1)) == 7
    assert target_system_of(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)) is None


def test_sysid_table_recipients() -> None:
    table: SysidTable[str] = SysidTable([MERGED])
    for sid in (1, 2, 3):
        table.add(sid, f"v{sid}")
    with pytest.raises(ValueError, match="sysid 2"):
        table.add(2, "again")
    assert table.fans_out(MERGED) and not table.fans_out(OTHER)
    assert table.recipients(3, 1, fans_out=False) == (Route.TARGETED, ["v3"])
    assert table.recipients(9, 1, fans_out=True) == (Route.TARGETED, [])  # not in the process
    assert table.recipients(0, 2, fans_out=True) == (Route.BROADCAST, ["v1", "v3"])
    assert table.recipients(None, 2, fans_out=False) == (Route.LOCAL, [])
    assert (table.get(2), table.get(7), list(table), len(table)) == ("v2", None, ["v1", "v2", "v3"], 3)


def _frame(seq: int, sysid: int = 255, target: int = 2) -> bytes:
    codec = mav.make_codec(sysid, 190)
    codec.seq = seq
    return Encoder(codec).encode(ml.MAVLink_command_long_message(target, 1, 176, 0, 1, 12, 0, 0, 0, 0, 0))


def test_deduplicator_handles_a_frame_once_within_the_window() -> None:
    d = Deduplicator(window_s=0.1)
    f = _frame(5)
    assert not d.is_duplicate(f, 0.0)
    assert d.is_duplicate(f, 0.01) and d.is_duplicate(f, 0.099)  # the copies via other sockets
    assert not d.is_duplicate(_frame(6), 0.02)  # the same command again (new seq): handled
    assert not d.is_duplicate(_frame(5, sysid=254), 0.03)  # another source's identical command
    assert not d.is_duplicate(f, 0.1)  # the window (from the first sighting) is over
    assert d.duplicates == 2


def test_deduplicator_of_parsed_messages() -> None:
    d = Deduplicator(window_s=1.0)
    msgs = mav.make_codec(1, 1).parse_buffer(_frame(9)) or []
    again = mav.make_codec(1, 1).parse_buffer(_frame(9)) or []
    assert not d.is_duplicate_msg(msgs[0], 0.0) and d.is_duplicate_msg(again[0], 0.5)


def test_deduplicator_memory_is_bounded() -> None:
    d = Deduplicator(window_s=10.0, max_entries=100)
    for i in range(1000):
        assert not d.is_duplicate(i.to_bytes(4, "little"), i * 0.001)
        assert len(d) <= 100
    assert d.is_duplicate((999).to_bytes(4, "little"), 1.0)  # the newest are still known
    assert not d.is_duplicate((0).to_bytes(4, "little"), 1.0)  # the oldest were forgotten
    d.is_duplicate(b"late", 20.0)  # everything older than the window expires
    assert len(d) == 1


def test_deduplicator_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="window_s"):
        Deduplicator(window_s=0.0)
    with pytest.raises(ValueError, match="max_entries"):
        Deduplicator(max_entries=0)
