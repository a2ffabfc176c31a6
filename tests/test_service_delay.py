"""The loop delay from ATTITUDE_TARGET echoes (roam_mav.service.delay), without sockets."""

from __future__ import annotations

import numpy as np
import pytest

from roam_mav.service.delay import DelayEstimator, as_float32

TS = 0.02


def feed(est, delay_periods, n=100, echo_every=5, hold=0):
    """Setpoints from states k*TS, thrust unique per state; the autopilot flies the one from
    ``delay_periods`` earlier (``hold`` more when the newest was lost) and echoes every
    ``echo_every`` periods."""
    for k in range(n):
        est.on_sent(k * TS, 0.5 + 1e-4 * k)
        j = k - delay_periods - hold
        if k % echo_every == 0 and j >= 0:
            est.on_echo(k * TS, as_float32(0.5 + 1e-4 * j))


@pytest.mark.parametrize("d", [1, 3, 7])
def test_the_smallest_echo_is_the_loop_delay(d):
    est = DelayEstimator(TS)
    feed(est, d)
    assert est.loop_s == pytest.approx(d * TS)
    assert est.periods == pytest.approx(d) and est.delay_s == pytest.approx(d * TS)


def test_held_setpoints_only_lengthen_samples():
    est = DelayEstimator(TS)
    feed(est, 3, n=50)
    feed_late = [(k, k - 3 - 2) for k in range(50, 100, 5)]
    for k, j in feed_late:  # two setpoints lost: the autopilot holds an older one
        est.on_sent(k * TS, 0.5 + 1e-4 * k)
        est.on_echo(k * TS, as_float32(0.5 + 1e-4 * j))
    assert est.periods == pytest.approx(3)


def test_ambiguous_and_unknown_echoes_are_not_samples():
    est = DelayEstimator(TS)
    est.on_sent(0.0, 0.5)
    est.on_sent(0.02, 0.5)    # the same thrust twice (e.g. at a clamp)
    est.on_echo(0.1, as_float32(0.5))
    est.on_echo(0.1, as_float32(0.7))  # not ours (the autopilot's own setpoint)
    assert est.loop_s is None and est.periods == 0 and est.delay_s == 0 and est.ambiguous == 1


def test_the_window_forgets_old_samples():
    est = DelayEstimator(TS, window_s=1.0)
    feed(est, 2, n=50)
    for k in range(50, 200):
        est.on_sent(k * TS, 0.6 + 1e-4 * k)
        if k % 5 == 0:
            est.on_echo(k * TS, as_float32(0.6 + 1e-4 * (k - 6)))
    assert est.periods == pytest.approx(6)  # the link got slower: the old samples are gone


def test_a_fraction_of_a_period_is_kept_not_rounded():
    """104 ms on a 20 ms period is 5.2 periods: compensated as such (the controller splits
    the fraction), not as 6, and the figure outlives the reset at a stop."""
    est = DelayEstimator(TS)
    for k in range(100):
        est.on_sent(k * TS, 0.5 + 1e-4 * k)
        if k % 5 == 0 and k >= 6:  # the echo stamped when the setpoint took effect
            j = k - 6
            est.on_echo(j * TS + 0.104, as_float32(0.5 + 1e-4 * j))
    assert est.delay_s == pytest.approx(0.104)
    assert est.periods == pytest.approx(5.2)
    est.reset()
    assert est.loop_s is None and est.delay_s == 0.0
    assert est.last_loop_s == pytest.approx(0.104)


def test_the_round_trip_counts_only_answers_to_our_own_requests():
    """TIMESYNC (delay.RoundTrip): a request's ts1 answered once is a sample; a request from
    the peer (tc1 = 0), an unknown, replayed or forged ts1 and an absurd time are not."""
    from roam_mav.service.delay import RoundTrip

    rt = RoundTrip()
    assert rt.rtt_s is None
    a = rt.request(10.0)
    b = rt.request(10.0)  # the same clock reading: still a distinct request
    assert b > a
    assert not rt.on_timesync(0, a, 10.2)           # a request, not an answer
    assert rt.on_timesync(123, a, 10.2)
    assert not rt.on_timesync(123, a, 10.25)        # replayed
    assert not rt.on_timesync(123, a + 7, 10.2)     # never asked
    assert rt.rtt_s == pytest.approx(0.2)
    assert rt.on_timesync(99, b, 10.05)
    assert rt.rtt_s == pytest.approx(0.05)          # the smallest of the last KEEP
    c = rt.request(20.0)
    assert not rt.on_timesync(1, c, 5.0)            # negative round trip
    assert rt.answers == 2 and rt.unmatched == 3
    for k in range(RoundTrip.PENDING + 3):          # bounded: old requests are forgotten
        rt.request(30.0 + k)
    assert len(rt.pending) == RoundTrip.PENDING


def test_the_round_trip_under_a_sustained_stream_of_forged_and_replayed_answers():
    """Ten minutes at 2 Hz in which every request's true answer (0.1 s, a third of them lost)
    comes among five forged ones: replays of earlier answers, ts1 never asked, a time from the
    future. The figure stays the true round trip, each forgery is counted, none is a sample."""
    from roam_mav.service.delay import RoundTrip

    rng = np.random.default_rng(3)
    rt = RoundTrip()
    answered, forged, lost = [], 0, 0
    for k in range(1200):
        now = 100.0 + 0.5 * k
        ts1 = rt.request(now)
        for _ in range(5):
            kind = rng.integers(3)
            if kind == 0 and answered:
                fake = int(rng.choice(answered))                    # a replay
            elif kind == 1:
                fake = ts1 + int(rng.integers(1, 10**6))            # never asked
            else:
                fake = int((now + 5.0) * 1e9)                       # a time from the future
            assert not rt.on_timesync(77, fake, now + 0.01)
            forged += 1
        if rng.random() < 1 / 3:
            lost += 1
            continue
        assert rt.on_timesync(77, ts1, now + 0.1)
        answered.append(ts1)
    assert rt.rtt_s == pytest.approx(0.1)
    assert rt.unmatched == forged and rt.answers == 1200 - lost
    assert len(rt.pending) <= RoundTrip.PENDING
