"""Trajectories without sockets (roam_mav/reference/trajectory.py, the trajectory input of
roam_mav/service/targets.py): interpolation (exact at the knots, continuous derivatives, exact
for polynomials), splice and replace, the hold after the last point, the CSV file and its
errors, TRAJECTORY_REPRESENTATION_WAYPOINTS decoding and what is refused, and the queue through
the governor (its rollout, the MPC's horizon, previews the trajectory's future points)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import test_targets
from test_targets import AP, OWN, SOURCES

from roam_mav.configio import ConfigError
from roam_mav.reference.governor import GovernedPath
from roam_mav.reference.trajectory import (
    Trajectory,
    TrajectoryFileError,
    TrajectoryPath,
    load_csv,
    splice,
    trim,
)
from roam_mav.service.config import ReferenceConfig, load_service_config
from roam_mav.service.link import mavlink
from roam_mav.service.targets import ReferenceInput, Refused, decode_trajectory, load_trajectory_file

NAN = math.nan
RNG = np.random.default_rng(7)


def poly_traj(coef, times, order):
    """Samples of sum coef[k] t^k ((6, 3) coefficients) at ``times``: p (order 1), p and v
    (3), p, v and a (5)."""
    t = np.asarray(times, float)
    P = sum(coef[k] * t[:, None] ** k for k in range(6))
    V = sum(k * coef[k] * t[:, None] ** (k - 1) for k in range(1, 6))
    A = sum(k * (k - 1) * coef[k] * t[:, None] ** (k - 2) for k in range(2, 6))
    return Trajectory(t, P, V if order >= 3 else None, A if order == 5 else None, None, None), P, V, A


@pytest.mark.parametrize("order", [5, 3, 1])
def test_interpolation_is_exact_for_a_polynomial_of_its_degree(order):
    coef = np.zeros((6, 3))
    coef[:order + 1] = RNG.normal(size=(order + 1, 3))
    knots = np.array([0.0, 0.3, 1.1, 1.5, 2.7])
    traj, *_ = poly_traj(coef, knots, order)
    path = TrajectoryPath(traj)
    t = np.linspace(0.0, 2.7, 97)  # at 2.7 (the last point) a linear end holds: v = 0
    t[-1] = 2.7 - 1e-9
    _, P, V, A = poly_traj(coef, t, 5)
    pos, vel, acc, _ = path.eval(t)
    np.testing.assert_allclose(pos, P, atol=1e-9)
    np.testing.assert_allclose(vel, V, atol=1e-8)
    if order >= 3:
        np.testing.assert_allclose(acc, A, atol=1e-7)


def test_exact_at_the_knots_and_continuous_derivatives_of_any_points():
    n = 6
    knots = np.cumsum(RNG.uniform(0.1, 0.8, n))
    p, v, a = RNG.normal(size=(n, 3)), RNG.normal(size=(n, 3)), RNG.normal(size=(n, 3))
    for order, vv, aa in ((5, v, a), (3, v, None), (1, None, None)):
        path = TrajectoryPath(Trajectory(knots, p, vv, aa, None, None))
        pos, vel, acc, _ = path.eval(knots)
        np.testing.assert_allclose(pos, p, atol=1e-12)
        if order >= 3:
            np.testing.assert_allclose(vel, v, atol=1e-12)
        if order == 5:
            np.testing.assert_allclose(acc, a, atol=1e-10)
        eps = 1e-9
        inner = knots[1:-1]
        lo, hi = path.eval(inner - eps), path.eval(inner + eps)
        # (linear: its acceleration is zero on both sides)
        for k, ok in ((0, True), (1, order >= 3), (2, order != 3)):
            jump = np.abs(lo[k] - hi[k]).max()
            assert (jump < 1e-4) == ok, (order, k, jump)  # a jump where not continuous: O(1)


def test_mixed_points_take_what_both_ends_give():
    t = [0.0, 1.0, 2.0]
    p = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
    v = [[1, 0, 0], [1, 0, 0], [NAN] * 3]   # the last point gives no velocity
    path = TrajectoryPath(Trajectory(t, p, v, None, None, None))
    _, vel, _, _ = path.eval(np.array([0.5, 1.5]))
    np.testing.assert_allclose(vel, [[1, 0, 0], [1, 0, 0]], atol=1e-12)  # cubic, then linear


def test_before_the_first_point_its_position_after_the_last_a_smooth_stop_and_a_hold():
    traj = Trajectory([1.0, 2.0], [[0, 0, 1], [1, 0, 1]], [[1, 0, 0], [1, 0, 0]],
                      [[0, 0, 0], [0, 0, 0]], None, None)
    path = TrajectoryPath(traj, stop_accel=1.2, stop_jerk=4.0)
    pos, vel, acc, _ = path.eval(np.array([0.0, 0.5]))
    np.testing.assert_allclose(pos, [[0, 0, 1]] * 2)
    np.testing.assert_allclose(vel, 0.0)
    assert path.stop_T > 0.5
    # continuous into the stop and out of it, within the limits, and held at the last point
    eps = 1e-7
    for tk in (2.0, path.t_rest):
        lo, hi = path.eval(np.array([tk - eps])), path.eval(np.array([tk + eps]))
        for k in range(3):
            np.testing.assert_allclose(lo[k], hi[k], atol=1e-4)
    ts = np.linspace(2.0, path.t_rest, 400)
    _, v_s, a_s, _ = path.eval(ts)
    assert np.linalg.norm(a_s, axis=1).max() <= 1.2 + 1e-9
    pos, vel, acc, _ = path.eval(np.array([path.t_rest + 0.01, path.t_rest + 100.0]))
    np.testing.assert_allclose(pos, [[1, 0, 1]] * 2, atol=1e-9)
    np.testing.assert_allclose(vel, 0.0, atol=1e-9)
    np.testing.assert_allclose(acc, 0.0, atol=1e-9)
    # ending at rest: held at once
    rest = TrajectoryPath(Trajectory([0.0, 1.0], [[0, 0, 0], [1, 0, 0]], [[0] * 3] * 2,
                                     [[0] * 3] * 2, None, None))
    assert rest.stop_T == 0.0
    np.testing.assert_allclose(rest.eval(np.array([1.0, 5.0]))[0], [[1, 0, 0]] * 2)


def test_yaw_the_short_way_round_held_where_not_given():
    traj = Trajectory([0.0, 1.0, 2.0], np.zeros((3, 3)), None, None, [3.0, -3.0, NAN], None)
    path = TrajectoryPath(traj, base_yaw=0.5)
    yaw = path.eval(np.array([0.0, 0.5, 1.0, 1.5, 3.0]))[3]
    step = 2 * math.pi - 6.0
    np.testing.assert_allclose(yaw, [3.0, 3.0 + step / 2, 3.0 + step, 3.0 + step, 3.0 + step])
    # yaw and yaw rate at both ends: the cubic Hermite, exact for a cubic
    tk = np.array([0.0, 0.7, 1.5])
    yk, rk = 0.2 + 0.5 * tk - 0.3 * tk ** 3, 0.5 - 0.9 * tk ** 2
    cub = TrajectoryPath(Trajectory(tk, np.zeros((3, 3)), None, None, yk, rk))
    tt = np.linspace(0.0, 1.49, 30)
    np.testing.assert_allclose(cub.eval(tt)[3], 0.2 + 0.5 * tt - 0.3 * tt ** 3, atol=1e-12)
    # nothing given: the base yaw
    np.testing.assert_allclose(TrajectoryPath(Trajectory([0.0, 1.0], np.zeros((2, 3)), None, None,
                                                         None, None), base_yaw=0.5).eval(
        np.array([0.5]))[3], [0.5])


def _tr(t0, n, x0=0.0):
    t = t0 + 0.5 * np.arange(n)
    return Trajectory(t, np.column_stack([x0 + t, 0 * t, 0 * t]), None, None, None, None)


def test_splice_keeps_the_old_points_before_the_new_start_and_replaces_the_rest():
    old = _tr(0.0, 5)                 # 0 .. 2 s
    new = _tr(1.2, 3, x0=10.0)        # 1.2 .. 2.2 s
    q, how = splice(old, new)
    assert how == "spliced"
    np.testing.assert_allclose(q.t, [0.0, 0.5, 1.0, 1.2, 1.7, 2.2])
    np.testing.assert_allclose(q.pos[:3, 0], [0.0, 0.5, 1.0])
    np.testing.assert_allclose(q.pos[3:, 0], 10.0 + np.array([1.2, 1.7, 2.2]))
    # at or before the old start: replaced
    q2, how = splice(q, _tr(0.0, 2, x0=5.0))
    assert how == "replaced" and len(q2) == 2
    assert splice(None, new) == (new, "replaced")
    # trimmed: only what evaluating from 1.1 s needs
    tq = trim(q, 1.1)
    np.testing.assert_allclose(tq.t, [1.0, 1.2, 1.7, 2.2])


# -- the CSV file ------------------------------------------------------------------------------

def test_csv_file_ned_to_enu(tmp_path):
    f = tmp_path / "t.csv"
    f.write_text("# a comment\nt,x,y,z,vx,vy,vz,ax,ay,az,yaw\n0,1,2,-3,0.1,0.2,-0.3,0,0,1,0\n"
                 "\n1.5,1,2,-3,0,0,0,0,0,0,1.5707963\n")
    tr = load_csv(f)
    np.testing.assert_allclose(tr.t, [0.0, 1.5])
    np.testing.assert_allclose(tr.pos[0], [2, 1, 3])
    np.testing.assert_allclose(tr.vel[0], [0.2, 0.1, 0.3])
    np.testing.assert_allclose(tr.acc[0], [0, 0, -1])
    np.testing.assert_allclose(tr.yaw, [math.pi / 2, 0.0], atol=1e-6)  # north, then east
    assert np.isnan(tr.yaw_rate).all()
    only_p = tmp_path / "p.csv"
    only_p.write_text("t,x,y,z\n0,0,0,0\n1,1,0,0\n")
    assert np.isnan(load_csv(only_p).vel).all()


@pytest.mark.parametrize("body, line, column, what", [
    ("", 0, None, "empty"),
    ("t,x,y,z\n", 0, None, "no points"),
    ("t,x,y,q\n0,0,0,0\n", 1, "q", "unknown column"),
    ("t,x,y\n0,0,0\n", 1, "z", "missing"),
    ("t,x,x,z\n0,0,0,0\n", 1, "x", "twice"),
    ("t,x,y,z,vx,vy\n0,0,0,0,0,0\n", 1, "vz", "come together"),
    ("t,x,y,z,ax,ay,az\n0,0,0,0,0,0,0\n", 1, "ax", "needs vx"),
    ("t,x,y,z,yaw_rate\n0,0,0,0,0\n", 1, "yaw_rate", "yaw"),
    ("t,x,y,z\n0,0,0,0\n1,0,nan,0\n", 3, "y", "not a finite number"),
    ("t,x,y,z\n0,0,0,0\n1,0,abc,0\n", 3, "y", "not a finite number"),
    ("t,x,y,z\n0,0,0,0\n1,0,,0\n", 3, "y", "not a finite number"),
    ("t,x,y,z\n0,0,0,0\n1,0,0\n", 3, None, "3 fields"),
    ("t,x,y,z\n0,0,0,0\n2,0,0,0\n2,1,0,0\n", 4, "t", "does not increase"),
    ("t,x,y,z\n1,0,0,0\n0.5,1,0,0\n", 3, "t", "does not increase"),
    ("t,x,y,z\n-1,0,0,0\n", 2, "t", "before the engagement"),
    ("t,x,y,z\n0,0,0,0\n1,0,0,5000\n", 3, "z", "max_position_m"),
])
def test_csv_errors_name_the_file_line_and_column(tmp_path, body, line, column, what):
    f = tmp_path / "bad.csv"
    f.write_text(body)
    with pytest.raises(TrajectoryFileError) as e:
        load_csv(f, max_position_m=1000.0)
    assert e.value.line == line and e.value.column == column, str(e.value)
    assert what in str(e.value) and str(f) in str(e.value)
    if line:
        assert f"bad.csv:{line}" in str(e.value)


def test_the_service_refuses_a_bad_file_at_start_naming_it(tmp_path):
    (tmp_path / "bad.csv").write_text("t,x,y,z\n0,0,0,0\n1,0,0,x\n")
    cfg = tmp_path / "svc.toml"
    cfg.write_text('base = "service"\n[reference]\ninput = "trajectory"\ntrajectory_file = "bad.csv"\n')
    scfg = load_service_config(str(cfg))
    with pytest.raises(ConfigError, match=r"reference.trajectory_file: .*bad.csv:3: column z"):
        load_trajectory_file(scfg)
    (tmp_path / "missing.toml").write_text('base = "service"\n[reference]\ninput = "trajectory"\n'
                                           'trajectory_file = "nope.csv"\n')
    with pytest.raises(ConfigError, match="nope.csv: cannot read"):
        load_trajectory_file(load_service_config(str(tmp_path / "missing.toml")))
    with pytest.raises(ConfigError, match="reference.trajectory_file"):
        load_service_config(None, {"reference": {"trajectory_file": "a.csv"}})  # input = mission


# -- TRAJECTORY_REPRESENTATION_WAYPOINTS -------------------------------------------------------

def wp_msg(pos, vel=None, acc=None, yaw=None, yaw_rate=None, t_us=10_000_000, src=(255, 190),
           valid=None, command=16):
    """A TRAJECTORY_REPRESENTATION_WAYPOINTS as it comes off the wire; rows NED, NaN-padded."""
    n = len(pos)

    def cols(rows, k):
        out = [NAN] * 5
        if rows is not None:
            for i, r in enumerate(rows):
                out[i] = float(r[k])
        return out

    def one(vals):
        out = [NAN] * 5
        if vals is not None:
            out[:len(vals)] = [float(v) for v in vals]
        return out

    tx = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    m = mavlink.MAVLink_trajectory_representation_waypoints_message(
        t_us, n if valid is None else valid, cols(pos, 0), cols(pos, 1), cols(pos, 2),
        cols(vel, 0), cols(vel, 1), cols(vel, 2), cols(acc, 0), cols(acc, 1), cols(acc, 2),
        one(yaw), one(yaw_rate), [command] * 5)
    out = mavlink.MAVLink(None).parse_buffer(bytes(m.pack(tx)))
    assert out and out[0].get_type() == "TRAJECTORY_REPRESENTATION_WAYPOINTS"
    return out[0]


def dec(m, dt=0.2):
    return decode_trajectory(m, SOURCES, 1000.0, dt, AP)


def test_waypoints_decoded_in_vehicle_time_and_enu():
    tr = dec(wp_msg([(1, 2, -3), (2, 2, -3)], vel=[(1, 0, 0), (1, 0, 0)],
                    acc=[(0, 0, 0.5), (0, 0, 0.5)], yaw=[0.0, NAN]), dt=0.25)
    np.testing.assert_allclose(tr.t, [10.0, 10.25])
    np.testing.assert_allclose(tr.pos, [[2, 1, 3], [2, 2, 3]])
    np.testing.assert_allclose(tr.vel[0], [0, 1, 0])
    np.testing.assert_allclose(tr.acc[0], [0, 0, -0.5])
    assert tr.yaw[0] == pytest.approx(math.pi / 2) and math.isnan(tr.yaw[1])
    assert np.isnan(tr.yaw_rate).all()


@pytest.mark.parametrize("kw, kind, text", [
    (dict(pos=[(0, 0, 0)], src=(42, 1)), "foreign_source", "not in reference.sources"),
    (dict(pos=[(0, 0, 0)], src=AP), "foreign_source", ""),
    (dict(pos=[(0, NAN, 0)]), "nonfinite", "point 0 position"),
    (dict(pos=[(0, 0, 0), (1, 0, 0)], vel=[(0, 0, 0), (1, NAN, 0)]), "nonfinite", "point 1 velocity"),
    (dict(pos=[(0, 0, 0)], acc=[(0, 0, 0)]), "unsupported", "acceleration without velocity"),
    (dict(pos=[(0, 0, 0)], valid=0), "malformed", "valid_points 0"),
    (dict(pos=[(0, 0, 0)], valid=6), "malformed", "valid_points 6"),
    (dict(pos=[(0, 0, 0)], t_us=1_700_000_000 * 10 ** 6), "time_base", "not boot time"),
    (dict(pos=[(0, 0, 0)], command=21), "unsupported", "command 21"),
    (dict(pos=[(0, 0, 0), (2000, 0, 0)]), "too_far", "point 1 beyond"),
])
def test_waypoints_refused(kw, kind, text):
    with pytest.raises(Refused) as e:
        dec(wp_msg(**kw))
    assert e.value.kind == kind and text in str(e.value)


# -- the queue through the governor ------------------------------------------------------------

def make(**over) -> ReferenceInput:
    return ReferenceInput(ReferenceConfig(input="trajectory", **over), OWN, AP, 0.02, 1000.0)


def engaged(ri, t_s=100.0, traj_file=None):
    ri.traj_file = traj_file
    return test_targets.engaged(ri, t_s=t_s)


def circle_chunk(t0, n=5, dt=0.2, r=1.0, w=0.5):
    """Points of a circle (NED, 2 m up) from vehicle time t0, position, velocity, acceleration."""
    t = t0 + dt * np.arange(n) - 100.0
    p = [(r * math.cos(w * s), r * math.sin(w * s), -2.0) for s in t]
    v = [(-r * w * math.sin(w * s), r * w * math.cos(w * s), 0.0) for s in t]
    a = [(-r * w * w * math.cos(w * s), -r * w * w * math.sin(w * s), 0.0) for s in t]
    return wp_msg(p, v, a, t_us=int(round(t0 * 1e6)))


def test_chunks_splice_and_the_governor_previews_the_trajectory():
    ri = make()
    path, x = engaged(ri)
    assert not ri.following  # nothing queued: hold
    for k in range(40):       # 10 Hz of 5-point chunks, 0.8 s ahead each
        t_s = 100.0 + 0.1 * k
        new = ri.on_target(circle_chunk(t_s), x, t_s)
        assert new is not None
        path = new
    c = ri.traj_counters
    assert c["accepted"] == 40 and c["spliced"] == 39 and c["replaced"] == 1, c
    assert ri.following and isinstance(path, GovernedPath)
    assert len(ri.queue) <= 16  # trimmed: 1 s back (a point a chunk) and 0.8 s ahead
    # on the trajectory by now (it started 1 m north of the engage point, the governor got there)
    t_now = 3.9
    tf = np.linspace(t_now, t_now + 0.7, 8)  # the horizon: future points of the trajectory
    gp = path.eval(tf)[0]
    src = path.source.eval(tf)[0]
    w = 0.5
    truth = np.column_stack([np.sin(w * tf), np.cos(w * tf), np.full(len(tf), 2.0)])  # ENU
    np.testing.assert_allclose(src, truth, atol=2e-4)  # quintic between 0.2 s knots
    np.testing.assert_allclose(gp, truth, atol=5e-3)
    # the end: said once, held at the last point
    assert ri.on_tick(103.9 + 0.79) is None and not ri.texts[-1][0].endswith("last point")
    ri.on_tick(103.9 + 0.81)
    assert c["ended"] == 1 and "trajectory ended" in ri.texts[-1][0]
    last = ri.queue.pos[-1]
    np.testing.assert_allclose(path.eval(np.array([30.0]))[0][0], last, atol=1e-3)
    assert ri.summary()["trajectory"]["ended"] == 1


def test_stale_or_refused_trajectories_change_nothing_and_are_said():
    ri = make()
    path, x = engaged(ri)
    path = ri.on_target(circle_chunk(100.0), x, 100.0)
    assert ri.on_target(circle_chunk(97.0), x, 100.5) is None          # ended 2.7 s ago
    assert ri.on_target(wp_msg([(0, NAN, 0)]), x, 100.5) is None
    assert ri.traj_counters["stale"] == 1 and ri.traj_counters["nonfinite"] == 1
    texts = " | ".join(t for t, _ in ri.texts)
    assert "ended 2.7 s ago" in texts and "not finite" in texts
    assert ri.path is path


def test_the_file_is_queued_at_the_engagement_from_the_engage_position():
    traj = Trajectory([0.0, 2.0], [[0, 0, 0], [1, 0, 0]], [[0] * 3] * 2, [[0] * 3] * 2, None, None)
    ri = make()
    path, x = engaged(ri, traj_file=traj)
    assert ri.following and ri.traj_counters["file_queued"] == 1
    np.testing.assert_allclose(ri.queue.t, [100.0, 102.0])
    src = path.source.eval(np.array([0.0, 1.0, 2.0, 9.0]))[0]
    np.testing.assert_allclose(src[:, 0], [0.0, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(src[:, 2], 2.0)  # from the engage position (2 m up)
    # a message splices into it
    ri.on_target(wp_msg([(0, 0.8, -2.0), (0, 2.0, -2.0)], t_us=101_000_000), x, 100.5)
    assert ri.traj_counters["spliced"] == 1
    np.testing.assert_allclose(ri.queue.t, [100.0, 101.0, 101.2])


def test_trajectories_are_counted_and_ignored_on_another_input():
    ri = ReferenceInput(ReferenceConfig(input="stream"), OWN, AP, 0.02, 1000.0)
    _, x = engaged(ri)
    assert ri.on_target(circle_chunk(100.0), x, 100.0) is None
    assert ri.traj_counters["ignored_input"] == 1 and "received" not in ri.counters


def test_random_waypoint_messages_never_raise_nor_make_a_reference_not_finite():
    rng = np.random.default_rng(3)
    ri = make()
    path, x = engaged(ri)
    specials = np.array([NAN, math.inf, -math.inf, 1e30, -1e30, 0.0, 1.0, -2.0, 5.0])
    for k in range(300):
        t_s = 100.0 + 0.05 * k

        def col():
            return [float(rng.choice(specials)) if rng.random() < 0.02 else float(rng.normal(0, 3))
                    for _ in range(5)]

        tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        t_us = int(rng.choice([0, int(t_s * 1e6), int(t_s * 1e6), int((t_s + 30) * 1e6), 2 ** 63,
                               1_700_000_000 * 10 ** 6]))
        m = mavlink.MAVLink_trajectory_representation_waypoints_message(
            t_us, int(rng.integers(1, 6) if rng.random() < 0.9 else rng.integers(0, 256)),
            *(col() for _ in range(11)),
            [int(rng.choice([16, 16, 16, 0, 65535, int(rng.integers(0, 65536))])) for _ in range(5)])
        msg_ = mavlink.MAVLink(None).parse_buffer(bytes(m.pack(tx)))[0]
        new = ri.on_target(msg_, x, t_s)
        path = new or path
        ri.on_tick(t_s)
        pos, vel, acc, yaw = path.eval(np.linspace(0.05 * k, 0.05 * k + 1.0, 51))
        assert np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(yaw))
    c = ri.traj_counters
    assert c["accepted"] >= 10, c  # some were taken (and flown) between the refused
    assert c["received"] == 300 and c["accepted"] + sum(
        c[k] for k in ("nonfinite", "malformed", "too_far", "time_base", "unsupported", "stale")) == 300, c


def test_roam_mav_run_with_a_bad_file_exits_2_with_one_line_naming_it(tmp_path):
    import subprocess
    import sys

    (tmp_path / "bad.csv").write_text("t,x,y,z,vx,vy,vz\n0,0,0,0,0,0,0\n1,1,0,0,0,abc,0\n")
    (tmp_path / "svc.toml").write_text('base = "service"\n[reference]\ninput = "trajectory"\n'
                                       'trajectory_file = "bad.csv"\n')
    r = subprocess.run([sys.executable, "-m", "roam_mav.cli", "run", "--config",
                        str(tmp_path / "svc.toml"), "--log-dir", str(tmp_path / "logs")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.csv:3: column vy: 'abc' is not a finite number" in lines[0], lines
