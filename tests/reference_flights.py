"""SITL flights over real UDP (roam_mav.harness.demo.Flight: roam-sitl and roam-mav as
processes) for the reference governor and the position-target input (issue 13): the figures
of docs/benchmarks.md's "Engaging in motion: the governor" and the helpers of
tests/test_reference_e2e.py.

    PYTHONPATH=. python tests/reference_flights.py [--out DIR]

* :func:`engage_in_motion`: the pilot switches to OFFBOARD while the vehicle moves (the SITL's
  ``faults.offboard_entry_velocity_ned_m_s``: its velocity set as it enters the mode), the
  mission a hover at the engage point; with and without the governor.
* :func:`figures`: from the service's tlog alone: the largest distance of the vehicle from the
  reference (REF_NED) and from the engage point, the longest run of setpoints at the thrust or
  tilt limit (faultbench's definitions), the thrust-limit setpoints, and when the observer's
  error |DHAT_LIN - DTRU_LIN| (the SITL's true disturbance) is back under 0.5 m/s^2 for good.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from roam_mav import telemetry as tm
from roam_mav.harness.demo import Flight
from roam_mav.harness.faultbench import limits_from_config, saturation, setpoints_from_tlog

ML = mavutil.mavlink


def series(tlog) -> dict:
    """Vehicle-time series (s) of the engaged flight: pos (t, n, e, d), vel, ref (t, n, e, d),
    dhat and dtru (t, x, y, z ENU m/s^2), targets (POSITION_TARGET_LOCAL_NED: t, n, e, d)."""
    m = mavutil.mavlink_connection(str(tlog))
    out = {k: [] for k in ("pos", "vel", "ref", "dhat", "dtru", "echo")}
    while (msg := m.recv_match(type=["LOCAL_POSITION_NED", "DEBUG_VECT",
                                     "POSITION_TARGET_LOCAL_NED"])) is not None:
        mt = msg.get_type()
        if mt == "LOCAL_POSITION_NED":
            out["pos"].append((msg.time_boot_ms / 1000.0, msg.x, msg.y, msg.z))
            out["vel"].append((msg.time_boot_ms / 1000.0, msg.vx, msg.vy, msg.vz))
        elif mt == "POSITION_TARGET_LOCAL_NED":
            out["echo"].append((msg.time_boot_ms / 1000.0, msg.x, msg.y, msg.z))
        elif msg.name in (tm.REF_NED, tm.DHAT_LIN, tm.DTRU_LIN):
            key = {tm.REF_NED: "ref", tm.DHAT_LIN: "dhat", tm.DTRU_LIN: "dtru"}[msg.name]
            out[key].append((msg.time_usec / 1e6, msg.x, msg.y, msg.z))
    return {k: np.array(v, float).reshape(-1, 4) for k, v in out.items()}


def figures(tlog, service_config, window_s: float = 10.0) -> dict:
    s = series(tlog)
    ref, pos = s["ref"], s["pos"]
    t0 = ref[0, 0]
    pos = pos[(pos[:, 0] >= t0) & (pos[:, 0] <= min(ref[-1, 0], t0 + window_s))]
    pos = pos[np.unique(pos[:, 0], return_index=True)[1]]
    ref_at = np.column_stack([np.interp(pos[:, 0], ref[:, 0], ref[:, k]) for k in (1, 2, 3)])
    dev = np.linalg.norm(pos[:, 1:] - ref_at, axis=1)
    excursion = np.linalg.norm(pos[:, 1:] - pos[0, 1:], axis=1)
    sps = setpoints_from_tlog(tlog)
    keep = (sps["t_s"] >= t0) & (sps["t_s"] <= t0 + window_s)
    lim = limits_from_config(service_config)
    sat = saturation(sps["t_s"][keep], sps["roll"][keep], sps["pitch"][keep], sps["thrust"][keep],
                     lim)
    vel = s["vel"]
    v0 = vel[np.searchsorted(vel[:, 0], t0)]
    dh, dt = s["dhat"], s["dtru"]
    dh = dh[(dh[:, 0] >= t0) & (dh[:, 0] <= t0 + window_s)]
    tru = np.column_stack([np.interp(dh[:, 0], dt[:, 0], dt[:, k]) for k in (1, 2, 3)])
    err = np.linalg.norm(dh[:, 1:] - tru, axis=1)
    over = np.flatnonzero(err >= 0.5)
    settle = 0.0 if not len(over) else (float(dh[over[-1] + 1, 0] - t0) if over[-1] + 1 < len(dh)
                                        else math.inf)
    return {"max_deviation_m": float(dev.max()), "max_excursion_m": float(excursion.max()),
            "engage_speed_m_s": float(np.linalg.norm(v0[1:])), "observer_error_max_m_s2": float(err.max()),
            "observer_settled_s": settle, "max_thrust_run_s": sat["max_thrust_run_s"],
            "thrust_limit_setpoints": sat["thrust_limit_setpoints"],
            "max_saturation_run_s": sat["max_saturation_run_s"],
            "tilt_limit_setpoints": sat["tilt_limit_setpoints"], "t_engage_s": t0}


def pilot_engage(f: Flight, after_s: float = 6.0) -> None:
    """Take off, wait, and switch to OFFBOARD as a pilot would (the service primes)."""
    f.start()
    f.takeoff()
    gcs = f.gcs
    gcs.wait(lambda: gcs.sim_t > after_s, 60, "the takeoff")
    # and until the takeoff is over (the autopilot's hold: AUTO.LOITER), plus 1 s: its climb
    # would add to the motion under test
    from roam_mav.modes import is_hold

    gcs.wait(lambda: gcs.hb is not None and is_hold("px4", gcs.hb.custom_mode), 60, "the hold")
    t_hold = gcs.sim_t
    gcs.wait(lambda: gcs.sim_t > t_hold + 1.0, 60, "the hover")
    for _ in range(50):
        if gcs.command(ML.MAV_CMD_DO_SET_MODE, 1, 6).result == ML.MAV_RESULT_ACCEPTED:
            break
        gcs.pump(0.1)
    f.wait_engaged(10)


def engage_in_motion(out: Path, governor: bool, speed_east_m_s: float = 2.0, fly_s: float = 8.0,
                     extra_service=(), reference_toml: str = "", velocity_ned=None) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = out / "service.toml"
    cfg.write_text('base = "service_demo"\n\n[engage]\nauto_engage = false\n\n[mission]\n'
                   f'kind = "hover"\n\n[reference]\ngovernor = {str(governor).lower()}\n'
                   + reference_toml)
    v = list(velocity_ned) if velocity_ned is not None else [0.0, speed_east_m_s, 0.0]
    kick = f"faults.offboard_entry_velocity_ned_m_s=[{v[0]}, {v[1]}, {v[2]}]"
    with Flight("roam", out / "flight", service_config=str(cfg), extra_sitl=["--set", kick],
                extra_service=list(extra_service)) as f:
        pilot_engage(f)
        f.fly(fly_s)
        assert f.stop_service() == 0
        tlog = f.tlog()
        svc_log = f.svc.output()
    fig = figures(tlog, cfg)
    fig.update({"tlog": str(tlog), "governor": governor, "speed_m_s": speed_east_m_s,
                "service_log_tail": svc_log[-1500:]})
    return fig


def send_target(gcs, pos_ned=None, vel_ned=None, acc_ned=None, yaw=None, target=(1, 191),
                frame=ML.MAV_FRAME_LOCAL_NED, t_ms: int = 0) -> None:
    """SET_POSITION_TARGET_LOCAL_NED from the ground station (the SITL forwards it to the
    companion's link); the parts not given are ignored in the type_mask."""
    mask = 0
    vals = []
    for v, bits in ((pos_ned, (1, 2, 4)), (vel_ned, (8, 16, 32)), (acc_ned, (64, 128, 256))):
        if v is None:
            mask |= sum(bits)
            vals += [0.0, 0.0, 0.0]
        else:
            vals += [float(c) for c in v]
    mask |= 2048 | (1024 if yaw is None else 0)
    gcs.mav.set_position_target_local_ned_send(t_ms, target[0], target[1], frame, mask, *vals,
                                               0.0 if yaw is None else float(yaw), 0.0)


def stream(gcs, fn, until_sim_t: float, rate_hz: float, timeout_wall_s: float = 120.0) -> int:
    """Call ``fn(sim_t)`` (which sends a target) every 1 / rate_hz of sim time until
    ``until_sim_t``, pumping the link; the sim clock is the vehicle's LOCAL_POSITION_NED on
    the ground station's link (10 Hz: a 2 Hz stream is on the clock's grid)."""
    import time

    n = 0
    next_t = gcs.sim_t
    t_end = time.monotonic() + timeout_wall_s
    while gcs.sim_t < until_sim_t:
        if time.monotonic() > t_end:
            raise TimeoutError(f"stream: sim time {gcs.sim_t:.2f} < {until_sim_t:.2f}")
        if gcs.sim_t >= next_t - 1e-6:
            fn(gcs.sim_t)
            n += 1
            next_t += 1.0 / rate_hz
        gcs.pump(0.002)
    return n


def statustexts(tlog) -> list[tuple[int, int, str]]:
    """(source system, component, text) of every STATUSTEXT in a tlog."""
    m = mavutil.mavlink_connection(str(tlog))
    out = []
    while (msg := m.recv_match(type="STATUSTEXT")) is not None:
        out.append((msg.get_srcSystem(), msg.get_srcComponent(), msg.text))
    return out


def stream_config(out: Path, extra: str = "") -> Path:
    cfg = Path(out) / "service_stream.toml"
    cfg.write_text('base = "service_demo"\n\n[reference]\ninput = "stream"\n' + extra)
    return cfg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="reference_flights_"))
    for v, gov in [(v, g) for v in ((0.0, 2.0, 0.0), (0.0, 0.0, -1.0), (0.0, 0.0, 1.0))
                   for g in (False, True)]:
        r = engage_in_motion(out / f"motion_{v[1]:g}_{v[2]:g}_gov{int(gov)}", gov, velocity_ned=v)
        r.pop("service_log_tail")
        print(f"engaged at {v} m/s NED, governor {'on' if gov else 'off'}: " +
              ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
