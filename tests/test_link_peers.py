"""protocol.link.peers: the peer table (eviction, expiry) and LinkQuality (loss, wrap, duplicates, rate)."""

from __future__ import annotations

import math

import pytest

from protocol.link import LinkQuality, PeerTable

OUT = ("127.0.0.1", 14550)


def _addr(i: int) -> tuple[str, int]:
    return ("127.0.0.1", 5000 + i)


# ------------------------------------------------------------------------------ peer table


def test_peer_table_keeps_outs_and_evicts_the_peer_heard_least_recently() -> None:
    table = PeerTable([OUT], max_peers=2, peer_timeout_s=10.0)
    a, _ = table.add(_addr(1), 1.0)
    b, _ = table.add(_addr(2), 2.0)
    a.last_seen_s = 3.0  # a spoke again: b is now the least recent
    c, evicted = table.add(_addr(3), 4.0)
    assert evicted is b
    assert [ch.addr for ch in table] == [OUT, _addr(1), _addr(3)]
    assert table.get(OUT) is not None and table.get(OUT).is_out  # type: ignore[union-attr]
    assert _addr(2) not in table and len(table) == 3 and c.last_seen_s == 4.0


def test_peer_table_expires_silent_peers_but_never_outs() -> None:
    table = PeerTable([OUT], max_peers=4, peer_timeout_s=5.0)
    table.add(_addr(1), 0.0)
    table.add(_addr(2), 3.0)
    assert table.expire(5.0) == []  # exactly the timeout: still known
    gone = table.expire(5.5)
    assert [c.addr for c in gone] == [_addr(1)]
    assert [c.addr for c in table] == [OUT, _addr(2)]
    assert [c.addr for c in table.expire(1e9)] == [_addr(2)] and [c.addr for c in table] == [OUT]


def test_peer_table_rejects_bad_limits() -> None:
    with pytest.raises(ValueError, match="max_peers"):
        PeerTable(max_peers=0)
    with pytest.raises(ValueError, match="peer_timeout_s"):
        PeerTable(peer_timeout_s=0.0)


# ---------------------------------------------------------------------------- link quality


def _feed(q: LinkQuality, seqs: list[int], t0: float = 0.0, dt: float = 0.01) -> float:
    t = t0
    for s in seqs:
        q.on_message(t, s)
        t += dt
    return t


def test_no_loss_in_order_across_the_wrap() -> None:
    q = LinkQuality()
    _feed(q, [(250 + i) % 256 for i in range(20)])  # 250..255, 0..13
    assert (q.received, q.lost, q.duplicates, q.loss_fraction) == (20, 0, 0, 0.0)


def test_gaps_count_lost_frames_also_across_the_wrap() -> None:
    q = LinkQuality()
    _feed(q, [10, 11, 14, 15])  # 12, 13 lost
    assert (q.received, q.lost) == (4, 2)
    q2 = LinkQuality()
    _feed(q2, [253, 254, 1, 2])  # 255, 0 lost across the wrap
    assert (q2.received, q2.lost) == (4, 2)
    assert q2.loss_fraction == pytest.approx(2 / 6)


def test_duplicates_are_ignored() -> None:
    q = LinkQuality()
    _feed(q, [5, 5, 6, 7, 6, 7, 8])
    assert (q.received, q.lost, q.duplicates) == (4, 0, 3)


def test_a_reordered_frame_takes_its_loss_back() -> None:
    q = LinkQuality()
    _feed(q, [1, 2, 4, 3, 5])  # 3 arrives late: counted lost at 4, taken back at 3
    assert (q.received, q.lost, q.duplicates) == (5, 0, 0)
    _feed(q, [3], t0=1.0)  # and a second copy of it is a duplicate
    assert (q.received, q.lost, q.duplicates) == (5, 0, 1)
    q2 = LinkQuality()
    _feed(q2, [255, 1, 0])  # late across the wrap
    assert (q2.received, q2.lost) == (3, 0)


def test_a_frame_from_before_the_first_one_is_not_a_negative_loss() -> None:
    q = LinkQuality()
    _feed(q, [10, 8])  # 8 was sent before we started listening
    assert (q.received, q.lost) == (2, 0)
    q2 = LinkQuality()
    _feed(q2, [10, 12, 8])  # 11 lost; 8 is older than the first frame: it does not take 11's loss back
    assert (q2.received, q2.lost) == (3, 1)


def test_a_long_silence_resynchronises_without_counting_a_loss() -> None:
    q = LinkQuality(resync_after_s=0.5)
    t = _feed(q, [1, 2, 3])
    q.on_message(t + 2.0, 200)  # after the outage: a new start, not 196 lost frames
    assert (q.received, q.lost) == (4, 0)
    q.on_message(t + 2.01, 202)
    assert q.lost == 1


def test_rate_over_the_last_second_and_age() -> None:
    q = LinkQuality()
    assert q.rate_hz(0.0) == 0.0 and q.age_s(5.0) == math.inf and q.last_seen_s is None
    t = _feed(q, [i % 256 for i in range(300)], dt=0.02)  # 50 Hz for 6 s
    assert q.rate_hz(t - 0.02) == pytest.approx(50.0, abs=1.0)
    assert q.age_s(t + 0.48) == pytest.approx(0.5)
    assert q.rate_hz(t + 0.5) == pytest.approx(25.0, abs=1.0)  # half the window is silent
    assert q.rate_hz(t + 2.0) == 0.0
    _feed(q, [44, 44, 44], t0=t + 3.0, dt=0.001)  # duplicates do not raise the rate
    assert q.rate_hz(t + 3.01) == pytest.approx(1.0)


def test_link_quality_rejects_bad_parameters() -> None:
    for kw in ({"window_s": 0.0}, {"reorder_window": 0}, {"reorder_window": 200}, {"resync_after_s": -1.0}):
        with pytest.raises(ValueError):
            LinkQuality(**kw)
