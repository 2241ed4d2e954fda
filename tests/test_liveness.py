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


# ------------------------------------------------------------------ the adaptive limit (gap_model)
import numpy as np  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from gcs.links.gap_model import GapModel, GapModelConfig  # noqa: E402
from gcs.service.config import LinkSection  # noqa: E402

#: the model's own fit, below the shipped floor (0.12 s, above security.fleet_silence_s)
ADAPTIVE = GapModelConfig(floor_s=0.06)
PERIOD = 0.02  # 50 Hz telemetry


def _arrivals(rng: np.random.Generator, secs: float, loss: float, jitter_s: float, t0: float = 0.0,
              period: float = PERIOD) -> list[float]:
    """Arrival times of a periodic stream: each datagram lost with probability ``loss``, delayed by
    U(0, jitter_s) (so reordered when the jitter exceeds the period), sorted as a receiver sees them."""
    n = int(secs / period)
    keep = rng.random(n) >= loss
    return np.sort((t0 + np.arange(n) * period + rng.uniform(0.0, jitter_s, n))[keep]).tolist()


def _losses(lv: Liveness, arrivals: list[float]) -> int:
    """Feed the arrivals; the link is judged just before each arrival (the longest silence it can see,
    stricter than any tick). Returns the number of up -> lost changes."""
    lost = 0
    for t in arrivals:
        lost += lv.update(t - 1e-9)
        lv.on_message(t)
    return lost


def _live(loss: float = 0.0, jitter_s: float = 0.002, secs: float = 20.0, seed: int = 0,
          period: float = PERIOD) -> tuple[Liveness, float]:
    lv = Liveness(0.25, 0.1, adaptive=ADAPTIVE)
    arr = _arrivals(np.random.default_rng(seed), secs, loss, jitter_s, period=period)
    assert _losses(lv, arr) == 0
    return lv, arr[-1]


def test_a_clean_50_hz_link_is_judged_in_under_a_tenth_of_a_second() -> None:
    lv, last = _live()
    assert ADAPTIVE.floor_s <= lv.timeout_s <= 0.10
    assert lv.model is not None and lv.model.fit is not None
    assert lv.model.fit.period_s == pytest.approx(PERIOD, rel=0.1)
    assert not lv.update(last + lv.timeout_s * 0.99)
    assert lv.update(last + 0.10 + 1e-6)  # the cut: lost within 0.1 s of the last frame
    assert lv.lost_at_s is not None and lv.lost_at_s - last <= 0.10


def test_the_limit_follows_the_loss_rate_past_the_old_timeout_only_when_demanded() -> None:
    """Clean, 5 % and 20 % loss: the limit rises with the loss; only the 20 % link's own statistics
    demand more than the old fixed 0.25 s (its fit), and nothing exceeds the hard ceiling."""
    clean = _live(0.0, 0.002)[0].timeout_s
    some = _live(0.05, 0.01)[0].timeout_s
    heavy = _live(0.2, 0.02)[0].timeout_s
    assert clean < some < 0.25 < heavy <= ADAPTIVE.max_s


@settings(max_examples=8, deadline=None, derandomize=True)
@given(loss=st.floats(0.0, 0.2), jitter_s=st.floats(0.0, 0.02), seed=st.integers(0, 2**32 - 1))
def test_no_false_loss_in_ten_minutes_of_five_links(loss: float, jitter_s: float, seed: int) -> None:
    """Up to 20 % loss and 0-20 ms jitter: 10 minutes of 5 links (150 000 datagrams) lose no link."""
    rng = np.random.default_rng(seed)
    for _ in range(5):
        lv = Liveness(0.25, 0.1, adaptive=ADAPTIVE)
        assert _losses(lv, _arrivals(rng, 600.0, loss, jitter_s)) == 0


def test_a_link_that_turns_lossy_is_caught_up_with_within_a_second() -> None:
    """A clean link (0.09 s limit) that suddenly drops 20 % with 20 ms jitter: the recent gaps raise the
    limit (0.09 s to over 0.15 s) within a second, and from then on no run of losses outlasts it (20 steps).
    (The first second is exposed: measured 0.003 false losses per such step over 300 steps.)"""
    for seed in range(20):
        rng = np.random.default_rng(seed)
        lv = Liveness(0.25, 0.1, adaptive=ADAPTIVE)
        _losses(lv, _arrivals(rng, 20.0, 0.0, 0.002) + _arrivals(rng, 1.0, 0.2, 0.02, t0=20.0))
        assert lv.timeout_s >= 0.15  # from 0.09
        assert _losses(lv, _arrivals(rng, 30.0, 0.2, 0.02, t0=21.0)) == 0


def test_an_outage_is_not_a_sample_of_the_link() -> None:
    """A 5 s cut then the clean stream again: the limit is the clean one (the cut's gap would have
    pushed it to the ceiling)."""
    lv, last = _live()
    before = lv.timeout_s
    assert lv.update(last + 0.5)
    rng = np.random.default_rng(1)
    for t in _arrivals(rng, 3.0, 0.0, 0.002, t0=last + 5.0):
        lv.on_message(t)
        lv.update(t)
    assert lv.up and lv.timeout_s == pytest.approx(before, abs=0.01)


def test_a_late_update_judges_on_arrival_times() -> None:
    """Ticks 0.3 s apart (a loaded machine) over a stream that never stopped: never lost, and the
    limit is fitted to the arrivals, not to the ticks; the loss of a stream that did stop is dated at
    its last frame + the limit, not at the tick that noticed."""
    lv = Liveness(0.25, 0.1, adaptive=ADAPTIVE)
    rng = np.random.default_rng(2)
    arr = _arrivals(rng, 20.0, 0.0, 0.002)
    lost = 0
    for k, t in enumerate(arr):
        lv.on_message(t)
        if k % 15 == 14:
            lost += lv.update(t + 0.001)
    assert lost == 0 and lv.timeout_s <= 0.10
    assert lv.update(arr[-1] + 1.0)  # noticed 1 s late
    assert lv.lost_at_s == pytest.approx(arr[-1] + lv.timeout_s)


def test_a_slow_link_raises_the_ceiling_to_five_periods() -> None:
    """A 5 Hz stream cannot be judged within 0.25 s: the ceiling becomes 5 periods (1 s), and 10 % loss
    over 10 minutes after its first 4 gaps (the warm-up knows no period yet) loses nothing."""
    rng = np.random.default_rng(5)
    lv = Liveness(0.25, 0.1, adaptive=ADAPTIVE)
    for t in (0.0, 0.2, 0.4, 0.6, 0.8):
        lv.on_message(t)
    assert lv.timeout_s == pytest.approx(1.0)
    assert _losses(lv, _arrivals(rng, 600.0, 0.1, 0.02, t0=1.0, period=0.2)) == 0
    assert lv.model is not None and lv.model.fit is not None
    assert 0.25 < lv.timeout_s <= 5 * lv.model.fit.period_s + 1e-9


def test_frames_of_one_datagram_are_not_gaps() -> None:
    m = GapModel()
    for _ in range(100):
        m.add(0.0)
    assert m.fit is None and m.timeout_s == ADAPTIVE.ceiling_s


def test_the_fixed_timeout_is_kept_without_a_model() -> None:
    lv = Liveness(0.25, 0.0)
    for k in range(1000):
        lv.on_message(k * PERIOD)
    assert lv.model is None and lv.timeout_s == 0.25


def test_the_config_builds_the_model_with_its_ceiling() -> None:
    cfg = LinkSection.model_validate({}).gap_model()
    assert cfg is not None and (cfg.floor_s, cfg.ceiling_s, cfg.max_s, cfg.phi) == (0.12, 0.25, 0.5, 9.0)
    assert LinkSection.model_validate({"link_adaptive": False}).gap_model() is None
    assert Liveness(0.2, 0.1, adaptive=cfg).timeout_s == 0.2  # the constructor's timeout is the ceiling


@pytest.mark.parametrize("kw", [{"floor_s": 0.3}, {"phi": 0.0}, {"min_gaps": 8}, {"tail_count": 200},
                                {"recent": 0}, {"max_s": math.inf},
                                {"ceiling_s": 0.6}])
def test_bad_model_parameters_are_refused(kw: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        GapModelConfig(**kw)  # type: ignore[arg-type]


def test_the_shipped_floor_holds_a_clean_link_at_0_12_s_and_is_checked_against_the_fleet_silence() -> None:
    """A clean link's fit (under 0.1 s) is held at the shipped floor: every link of a stalled fleet then
    goes down only after all of them were silent security.fleet_silence_s (one common-mode outage)."""
    from gcs.service.config import ServeConfig, ServeConfigError, build_serve_config

    cfg = LinkSection.model_validate({}).gap_model()
    assert cfg is not None
    lv = Liveness(0.25, 0.1, adaptive=cfg)
    t = 0.0
    for _ in range(2000):  # 40 s of a clean 50 Hz link
        t += PERIOD
        lv.on_message(t)
        lv.update(t)
    assert lv.timeout_s == pytest.approx(0.12)
    assert ServeConfig.model_validate({}).link.link_timeout_floor_s > ServeConfig.model_validate(
        {}).security.fleet_silence_s
    with pytest.raises(ServeConfigError, match=r"floor_s .* must exceed security\.fleet_silence_s"):
        build_serve_config({"link": {"link_timeout_floor_s": 0.08}})
