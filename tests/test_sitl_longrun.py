"""Long runs: the disturbance noise costs O(1) per sample with bounded memory and the same values
as one large draw; nothing the SITL keeps grows with the number of lockstep steps."""

from __future__ import annotations

import re
import time

import numpy as np
from pymavlink import mavutil

from roam_mav.config import DisturbanceConfig
from roam_mav.configio import from_dict
from roam_mav.disturbance import NOISE_CHUNK_ROWS, NOISE_WINDOW_CHUNKS, Disturbance
from sitl.config import load_sitl_config
from sitl.server import SitlServer
from sitl.vehicle import Vehicle

SIGMA = (0.02, 0.02, 0.02, 0.015, 0.015, 0.015)
HOLD = 0.02


def noise_only(hold=HOLD) -> DisturbanceConfig:
    return from_dict(DisturbanceConfig, {"noise_std": list(SIGMA), "noise_hold_s": hold})


def reference_noise(seed: int, rows: int) -> np.ndarray:
    """The formula of the implementation before chunking: one draw of the whole table."""
    return np.random.default_rng(seed).standard_normal((rows, 6)) * np.asarray(SIGMA)


def array_bytes(obj) -> int:
    """Bytes of the numpy arrays an object holds (directly or in dict / list attributes)."""
    total = 0
    for v in vars(obj).values():
        items = v.values() if isinstance(v, dict) else (v if isinstance(v, list | tuple) else [v])
        total += sum(x.nbytes for x in items if isinstance(x, np.ndarray))
    return total


# the window of noise chunks plus the model's six coefficient vectors (amplitude ... gust)
WINDOW_BYTES = NOISE_WINDOW_CHUNKS * NOISE_CHUNK_ROWS * 6 * 8 + 6 * 6 * 8


def test_noise_is_bit_identical_to_one_large_draw():
    n = 200_000
    ref = reference_noise(7, n)
    d = Disturbance(noise_only(), seed=7)
    # mid-hold and exactly on the hold boundaries (k * hold, as the simulations ask)
    mid = np.array([d(k * HOLD + 0.5 * HOLD) for k in range(n)])
    assert np.array_equal(mid, ref)
    d2 = Disturbance(noise_only(), seed=7)
    edges = np.array([d2(k * HOLD) for k in range(0, n, 97)])
    assert np.array_equal(edges, ref[::97])
    # the paper's full d(t) (sinusoid + noise), as the old table gave it
    paper = load_sitl_config("configs/sitl.toml").disturbance
    d3 = Disturbance(paper, seed=0)
    sig = np.asarray(paper.noise_std)
    raw = np.random.default_rng(0).standard_normal((3000, 6))
    w, amp = 2 * np.pi * np.asarray(paper.frequency_hz), np.asarray(paper.amplitude)
    ph = np.asarray(paper.phase_rad)
    for k in range(0, 3000, 7):
        t = k * paper.noise_hold_s
        assert np.array_equal(d3(t), amp * np.sin(w * t + ph) + np.asarray(paper.constant) + raw[k] * sig)


def test_noise_at_ten_thousand_seconds_is_o1_bounded_and_exact():
    k_far = int(round(10_000 / HOLD))                      # t = 10,000 s: row 500,000
    ref = reference_noise(3, k_far + 5000)
    d = Disturbance(noise_only(), seed=3)
    assert np.array_equal(d(0.0), ref[0])
    assert np.array_equal(d(10_000.0), ref[k_far])         # a jump draws through, once
    assert array_bytes(d) <= WINDOW_BYTES
    # from there on every sample draws at most one chunk, never the whole table again
    drawn = d.noise_rows_drawn
    for k in range(k_far, k_far + 5000):
        before = d.noise_rows_drawn
        assert np.array_equal(d(k * HOLD), ref[k])
        assert d.noise_rows_drawn - before <= NOISE_CHUNK_ROWS
        assert array_bytes(d) <= WINDOW_BYTES
    assert d.noise_rows_drawn - drawn <= 5000 + NOISE_CHUNK_ROWS
    # a query older than the window is still exact (redrawn from the seed), and bounded
    assert np.array_equal(d(1.0), ref[50])
    assert array_bytes(d) <= WINDOW_BYTES
    assert np.array_equal(d((k_far + 4999) * HOLD), ref[k_far + 4999])


def test_a_long_sequential_walk_holds_a_bounded_table():
    d = Disturbance(noise_only(), seed=1)
    ref = reference_noise(1, 60_000)
    for k in range(0, 60_000, 3):                          # 20 minutes of noise, 3 per hold
        assert np.array_equal(d(k * HOLD + 0.001), ref[k])
    assert array_bytes(d) <= WINDOW_BYTES
    assert d.noise_rows_held <= NOISE_WINDOW_CHUNKS * NOISE_CHUNK_ROWS


def _container_sizes(root) -> dict[str, int]:
    """len() of every container (size of every array) reachable from ``root`` through objects
    of sitl, roam_mav and pymavlink, by attribute path; integer keys and indices folded to [*]
    and their sizes summed (so a sliding window of chunks counts as one size)."""
    out: dict[str, int] = {}
    seen: set[int] = set()

    def add(path, n):
        p = re.sub(r"\[\d+\]", "[*]", path)
        out[p] = out.get(p, 0) + n

    def walk(o, path, depth):
        if id(o) in seen or depth > 8:
            return
        seen.add(id(o))
        if isinstance(o, np.ndarray):
            add(path, o.size)
        elif isinstance(o, list | tuple | set | frozenset | dict | bytearray | bytes):
            add(path, len(o))
            if isinstance(o, dict):
                for k, v in list(o.items()):
                    walk(v, f"{path}[{k!r}]", depth + 1)
            elif isinstance(o, list | tuple):
                for i, v in enumerate(o[:50]):
                    walk(v, f"{path}[{i}]", depth + 1)
        elif (type(o).__module__ or "").split(".")[0] in ("sitl", "roam_mav", "pymavlink") \
                and hasattr(o, "__dict__"):
            for k, v in vars(o).items():
                walk(v, f"{path}.{k}", depth + 1)

    walk(root, "server", 0)
    return out


def test_nothing_the_sitl_keeps_grows_with_lockstep_steps():
    """A real lockstep server (in this process) on real UDP, with the paper's disturbance and a
    client that arms and drives it: the containers after 80 s of sim time are no larger than
    after 30 s (the noise window is full by then and has moved on by two chunks since)."""
    c = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=191)
    port = c.port.getsockname()[1]
    cfg = load_sitl_config("configs/sitl.toml", {"timing": {"lockstep_timeout_s": 5.0}})
    srv = SitlServer(cfg, links=[f"udpout:127.0.0.1:{port}"], lockstep=True, log=lambda s: None)
    try:
        def drain():
            while c.recv_msg() is not None:
                pass

        srv.send_telemetry()
        time.sleep(0.05)
        drain()
        c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)   # arm: climbs and holds

        def run(n):
            for _ in range(n):
                c.mav.set_attitude_target_send(int(srv.vehicle.t * 1000), 1, 1, 7,
                                               [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)
                assert srv.step_lockstep()
                drain()

        run(1500)
        mid = _container_sizes(srv)
        run(2500)
        end = _container_sizes(srv)
        assert srv.vehicle.t >= 80.0 - 1e-9 and srv.vehicle.plant.p[2] < -1.0  # flying
        grew = {k: (mid.get(k), n) for k, n in end.items() if n > mid.get(k, 0)}
        assert not grew, grew
        assert srv.vehicle.plant.disturbance.noise_rows_drawn >= 3 * NOISE_CHUNK_ROWS
    finally:
        srv.close()
        c.close()


def test_vehicle_events_are_bounded_when_nobody_drains_them():
    """In-process use (QuadrotorEnv, the bench) never sends the events out as STATUSTEXT."""
    v = Vehicle(load_sitl_config("configs/sitl_calm.toml"))
    for k in range(10_000):
        v.event(6, f"event {k}")
    assert len(v.events) <= 100 and Vehicle.MAX_EVENTS <= 100
    assert v.events[-1] == (6, "event 9999")                # the newest are kept
