"""Link liveness with hysteresis (gcs.links.liveness)."""

from __future__ import annotations

import math

import pytest

from gcs.links.liveness import LinkState, Liveness


def test_never_heard_then_up_after_recover_then_lost_after_timeout() -> None:
    lv = Liveness(timeout_s=0.25, recover_s=0.1)
    assert lv.state is LinkState.NEVER and not lv.up and math.isinf(lv.age_s(0.0))
    changes = [t for t in (0.0, 0.02, 0.04, 0.06, 0.08, 0.10, 0.12) if lv.on_message(t)]
    assert changes == [0.10] and lv.up and lv.up_at_s == 0.10
    assert not lv.update(0.12 + 0.25)  # exactly the timeout: still up
    assert lv.update(0.12 + 0.2501)
    assert lv.state is LinkState.LOST and lv.lost_at_s == pytest.approx(0.37)


def test_a_gappy_stream_does_not_come_back_up() -> None:
    """Back from a loss only after recover_s of messages without a gap of timeout_s: one message
    every 0.3 s (each gap > the 0.25 s timeout) never counts as recovered."""
    lv = Liveness(timeout_s=0.25, recover_s=0.1)
    for t in (0.0, 0.05, 0.1):
        lv.on_message(t)
    assert lv.up
    assert lv.update(0.4)
    flips = 0
    for k in range(20):
        t = 0.7 + 0.3 * k
        flips += lv.on_message(t)
        flips += lv.update(t + 0.01)
    assert flips == 0 and lv.state is LinkState.LOST


def test_twenty_percent_drops_at_50_hz_never_lose_the_link() -> None:
    import random

    rng = random.Random(7)
    lv = Liveness(timeout_s=0.25, recover_s=0.1)
    lost = 0
    for k in range(50 * 60):  # a minute at 50 Hz
        t = k * 0.02
        if rng.random() >= 0.2:
            lv.on_message(t + rng.uniform(0.0, 0.02))
        lost += lv.update(t + 0.02)
    assert lost == 0 and lv.up


@pytest.mark.parametrize(("timeout", "recover"), [(0.0, 0.1), (-1.0, 0.1), (math.inf, 0.1), (0.25, -0.1)])
def test_bad_parameters_are_refused(timeout: float, recover: float) -> None:
    with pytest.raises(ValueError):
        Liveness(timeout, recover)
