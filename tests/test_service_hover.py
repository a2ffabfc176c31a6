"""The online hover-thrust estimate (roam_mav.service.hover) without sockets: the filter on a
synthetic vertical channel, its bounds, gaps and bad input; the thrust map it sets; its config.
The SITL flight over real UDP: tests/test_service_e2e.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from roam_mav.configio import ConfigError
from roam_mav.service.config import HoverThrustConfig, SetpointConfig, load_service_config
from roam_mav.service.hover import HoverThrustEstimator, HoverThrustKF
from roam_mav.service.setpoint import ThrustModel

G = 9.81
H0 = 0.5  # the configured hover thrust


def vertical_flight(est: HoverThrustEstimator, h_true: float, duration_s: float, *, seed=0,
                    dt=0.02, jitter_s=0.002, accel_noise=0.3, tilt=0.1, gaps=(), t0=0.0):
    """A vertical channel a = g u cos(tilt)^2 / h_true - g + noise, the thrust u around the
    true hover thrust (what a closed loop settles on) with some excitation, states stamped
    with jittered times; ``gaps``: (start, length) of no states. The estimate after each
    state, with its time."""
    rng = np.random.default_rng(seed)
    t, v = t0, 0.0
    out = []
    ct = math.cos(tilt) ** 2
    while t < t0 + duration_s:
        u = h_true * (1.0 + 0.05 * math.sin(2.0 * t)) / ct
        est.on_setpoint(t, u)       # in effect from this sample on
        step = dt + rng.uniform(-jitter_s, jitter_s)
        a = G * u * ct / h_true - G + rng.normal(0.0, accel_noise)
        v += a * step
        t += step
        if any(s <= t - t0 < s + n for s, n in gaps):
            continue
        est.on_state(t, v, tilt, tilt)
        out.append((t - t0, est.estimate))
    return np.array(out)


def converged_from(track: np.ndarray, h_true: float, tol: float = 0.03) -> float:
    """The time from which the estimate stays within ``tol`` of the truth (inf: never)."""
    bad = np.flatnonzero(np.abs(track[:, 1] / h_true - 1.0) > tol)
    if not len(bad):
        return 0.0
    return math.inf if bad[-1] + 1 >= len(track) else float(track[bad[-1] + 1, 0])


@pytest.mark.parametrize("factor", [1.3, 0.7])
def test_converges_within_5_s_from_a_30_percent_wrong_start(factor):
    est = HoverThrustEstimator(HoverThrustConfig(enabled=True), H0, G)
    h_true = H0 * factor
    track = vertical_flight(est, h_true, 10.0)
    tc = converged_from(track, h_true)
    assert tc < 5.0, tc
    assert est.estimate == pytest.approx(h_true, rel=0.01)
    assert est.used == est.estimate and est.in_bounds and not est.events
    assert est.counters["fused"] > 80 and est.counters["gated"] < 5


def test_without_noise_it_is_exact_and_its_variance_shrinks():
    est = HoverThrustEstimator(HoverThrustConfig(enabled=True), H0, G)
    vertical_flight(est, 0.62, 10.0, accel_noise=0.0, jitter_s=0.0)
    assert est.estimate == pytest.approx(0.62, rel=1e-3)
    assert est.std < 0.2 * HoverThrustConfig().initial_std


def test_out_of_bounds_keeps_the_configured_value_and_says_so():
    cfg = HoverThrustConfig(enabled=True, max_deviation=0.2)
    est = HoverThrustEstimator(cfg, H0, G)
    vertical_flight(est, 0.7, 8.0)  # 40 % over the configured 0.5: implausible here
    assert est.estimate == pytest.approx(0.7, rel=0.02)
    assert not est.in_bounds and est.used == H0
    assert est.counters["out_of_bounds"] == 1
    assert len(est.events) == 1
    text, warn = est.events[0]
    assert warn and "out of 0.40..0.60" in text and "use 0.500" in text and len(text) <= 50
    est.events.clear()
    vertical_flight(est, 0.55, 20.0, t0=100.0)  # back within the bounds (slower: P is small)
    assert est.in_bounds and est.used == est.estimate == pytest.approx(0.55, rel=0.03)
    assert len(est.events) == 1 and not est.events[0][1] and "back in" in est.events[0][0]


def test_nothing_is_fused_across_a_gap_and_a_reordered_sample_restarts_the_window():
    cfg = HoverThrustConfig(enabled=True)
    est = HoverThrustEstimator(cfg, H0, G)
    track = vertical_flight(est, 0.6, 6.0, gaps=((2.0, 0.5), (4.0, 0.3)))
    assert est.counters["gaps"] == 2
    assert converged_from(track, 0.6) < 5.0
    # a window that would span the gap would see the velocity change of 0.5 s as one window's
    # acceleration: the fused windows are only those of up to max_gap_s between samples
    est2 = HoverThrustEstimator(cfg, H0, G)
    est2.on_setpoint(0.0, 0.5)
    est2.on_state(0.00, 0.0, 0.0, 0.0)
    est2.on_state(0.02, 0.0, 0.0, 0.0)
    assert not est2.on_state(0.50, -5.0, 0.0, 0.0)   # 0.48 s later: a gap, not -10 m/s^2
    assert not est2.on_state(0.49, -5.0, 0.0, 0.0)   # back in time
    assert est2.counters["gaps"] == 1 and est2.counters["reordered"] == 1
    assert est2.estimate == H0 and est2.counters["fused"] == 0


@pytest.mark.parametrize("bad", [
    dict(vz=math.nan), dict(vz=math.inf), dict(t=math.nan), dict(roll=math.nan),
    dict(roll=1.3),                    # 75 deg of tilt: the vertical thrust says too little
    dict(vz=-30.0),                    # 30 m/s^2 over a window: absurd
    dict(u=math.nan), dict(u=7.0), dict(u=-1.0), dict(u=0.0), dict(u=1.0),  # clamps, absurd
])
def test_nan_and_absurd_input_is_rejected_and_never_raises(bad):
    est = HoverThrustEstimator(HoverThrustConfig(enabled=True), H0, G, (0.05, 0.95))
    u = bad.get("u", 0.5)
    est.on_setpoint(0.0, u)
    est.on_state(0.0, 0.0, 0.0, 0.0)
    est.on_state(0.06, 0.0, 0.0, 0.0)
    fused = est.on_state(bad.get("t", 0.12), bad.get("vz", 0.0), bad.get("roll", 0.0), 0.0)
    assert not fused and est.estimate == H0 and est.used == H0
    assert math.isfinite(est.std) and est.counters["fused"] == 0


def test_the_filter_rejects_a_wild_measurement_then_opens_up_when_they_persist():
    kf = HoverThrustKF(0.5, 0.01, 0.005, 1.0, 3.0, G, recover_s=1.0)
    P = kf.P
    assert not kf.fuse(-9.0, 0.5, 0.1)          # ~9 sigma: gated
    assert kf.h == 0.5 and kf.P == P
    for _ in range(10):                          # a persistent offset: the variance opens up
        kf.fuse(-9.0, 0.5, 0.1)
    assert kf.P >= 0.01 ** 2
    assert not kf.fuse(math.nan, 0.5, 0.1) and not kf.fuse(0.0, -0.5, 0.1) and not kf.fuse(0.0, 0.5, 0.0)


def test_the_thrust_map_takes_the_estimate_and_never_a_nan():
    spc = SetpointConfig()
    tm = ThrustModel(spc, 12.75, 0.65 * G)
    assert tm.hover_norm == pytest.approx(0.65 * G / 12.75)
    assert tm.normalized(0.65 * G) == pytest.approx(tm.hover_norm)
    tm.set_hover_norm(0.65)
    assert tm.normalized(0.65 * G) == pytest.approx(0.65)
    assert tm.normalized(0.5 * 0.65 * G) == pytest.approx(0.325)
    for bad in (math.nan, math.inf, 0.0, -0.3, 1.5):
        tm.set_hover_norm(bad)
        assert tm.hover_norm == tm.hover_norm_configured
    hover = ThrustModel(dataclasses.replace(spc, thrust_model="hover", hover_throttle=0.4), 12.75, 6.0)
    assert hover.hover_norm == pytest.approx(0.4)
    hover.set_hover_norm(0.52)
    assert hover.normalized(3.0) == pytest.approx(0.26)


def test_config_keys_are_checked_by_name(tmp_path):
    assert not load_service_config().hover_thrust.enabled  # off in the shipped presets
    p = tmp_path / "s.toml"
    p.write_text('base = "service"\n[hover_thrust]\nenabeld = true\n')
    with pytest.raises(ConfigError, match=r"hover_thrust\.enabeld: unknown key"):
        load_service_config(p)
    p.write_text('base = "service"\n[hover_thrust]\nmax_deviation = 1.5\n')
    with pytest.raises(ConfigError, match=r"hover_thrust\.max_deviation: must be <= 0.95"):
        load_service_config(p)
    p.write_text('base = "service"\n[hover_thrust]\nenabled = true\ninitial = 0.65\n')
    assert load_service_config(p).hover_thrust.initial == 0.65


def test_the_service_says_so_by_statustext_and_a_failing_estimate_never_fails_the_step():
    from collections import Counter
    from types import SimpleNamespace

    from roam_mav.service.core import FlightCore
    from roam_mav.service.link import mavlink

    texts, maps = [], []
    est = HoverThrustEstimator(HoverThrustConfig(enabled=True, max_deviation=0.2), H0, G)
    svc = SimpleNamespace(hover=est, counters=Counter(),
                          bridge=SimpleNamespace(set_hover_norm=maps.append),
                          statustext=lambda text, sev: texts.append((text, sev)))
    track = vertical_flight(est, 0.7, 8.0)
    x = np.zeros(12)
    FlightCore.hover_step(svc, x, float(track[-1, 0]) + 0.02)
    assert maps == [H0]  # out of bounds: the configured hover thrust in the map
    assert len(texts) == 1 and texts[0][1] == mavlink.MAV_SEVERITY_WARNING and "out of" in texts[0][0]
    assert not est.events
    est.on_state = None  # not callable: the estimate fails, the step goes on with the map
    FlightCore.hover_step(svc, x, 100.0)
    assert svc.counters["hover_errors"] == 1 and maps[-1] == H0


def test_an_initial_value_outside_the_bounds_is_never_used_and_said():
    est = HoverThrustEstimator(HoverThrustConfig(enabled=True, initial=0.9), H0, G)
    assert est.used == H0 and not est.in_bounds
    assert len(est.events) == 1 and "out of" in est.events[0][0]
