"""Where a long loop delay's cost comes from (issue 10): the attitude preset flown in process on
the SITL's plant (``roam_mav.harness.closedloop.fly``, the paper's path and disturbance, 20 s, seeds 0-2)
with 0, 2 + 3 and 5 + 5 periods of loop delay, compensated, and the disturbance the MPC is fed
replaced as the row says:

    PYTHONPATH=. python tests/delay_study.py          # about 1 min

* ``estimate``: the AST-SMO's estimate, as flown (the product);
* ``true now``: the true disturbance at the state's sample time (an oracle without the
  observer's error);
* ``true when it acts``: the true disturbance when the setpoint takes effect (an oracle of the
  disturbance's change over the delay, held constant over the horizon);
* ``estimate + true change``: the estimate plus the true change over the delay;
* ``estimate + filtered slope``: the estimate extrapolated over the delay with its own slope
  (a first-order low-pass of tau = 0.05 s, then its difference, low-passed again; clamped to
  1.5 m/s^3): what a real predictor could do;
* ``R x4``, ``R x16``: the estimate, with the MPC's input weights (``mpc.r_diag``) 4 and 16
  times larger (a slower loop).

Not a test: a study whose figures are in docs/benchmarks.md. The oracles reach into the SITL's
plant and the controller's observer hook, which nothing in the product does.
"""

from __future__ import annotations

import os
import sys
import tempfile

import numpy as np

import roam_mav.harness.closedloop as cl
from roam_mav.config import load_config
from roam_mav.controller import Controller

DELAYS = [(0, 0), (2, 3), (5, 5)]
SEEDS = range(3)


def run(cfg, feed=None):
    """NPE averages per delay and seed, with the fed disturbance replaced by ``feed``."""
    plant = {}
    env_cls, obs, step = cl.QuadrotorEnv, Controller._observe, Controller.step

    class Env(env_cls):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            plant["d"] = self.vehicle.plant.disturbance

    def observe(self, t, x, model):
        d = obs(self, t, x, model)
        return d if d is None or feed is None else feed(self, t, d, plant["d"])

    def stepped(self, t, x, delay_s=0.0, deadline=None):
        self.lead_s = delay_s + self.rotor_lag_s
        return step(self, t, x, delay_s, deadline)

    cl.QuadrotorEnv, Controller._observe, Controller.step = Env, observe, stepped
    try:
        return [[cl.fly(cfg, "roam", duration_s=20, state_delay=a, command_delay=b,
                        seed=s).npe_avg_m for s in SEEDS] for a, b in DELAYS]
    finally:
        cl.QuadrotorEnv, Controller._observe, Controller.step = env_cls, obs, step


def true_now(c, t, d, dist):
    return np.array(dist(t), float)


def true_acting(c, t, d, dist):
    return np.array(dist(t + c.lead_s), float)


def plus_true_change(c, t, d, dist):
    d = d.copy()
    d[:3] += (np.asarray(dist(t + c.lead_s)) - np.asarray(dist(t)))[:3]
    return d


def plus_filtered_slope(c, t, d, dist, tau=0.05, clamp=1.5):
    ts = c.ts
    if not hasattr(c, "_lp"):
        c._lp, c._slope = d[:3].copy(), np.zeros(3)
        return d
    a = ts / (tau + ts)
    lp = c._lp + a * (d[:3] - c._lp)
    c._slope += a * ((lp - c._lp) / ts - c._slope)
    c._lp = lp
    d = d.copy()
    d[:3] += np.clip(c._slope, -clamp, clamp) * c.lead_s
    return d


def scaled_r(k):
    base = load_config("attitude")
    f = os.path.join(tempfile.mkdtemp(), "r.toml")
    r = ", ".join(f"{k * v!r}" for v in base.mpc.r_diag)
    with open(f, "w") as fh:
        fh.write(f'base = "attitude"\n[mpc]\nr_diag = [{r}]\n')
    return load_config(f)


def main() -> int:
    cfg = load_config("attitude")
    rows = [("estimate", cfg, None), ("true now", cfg, true_now),
            ("true when it acts", cfg, true_acting),
            ("estimate + true change", cfg, plus_true_change),
            ("estimate + filtered slope", cfg, plus_filtered_slope),
            ("R x4", scaled_r(4.0), None), ("R x16", scaled_r(16.0), None)]
    print("| disturbance fed | " + " | ".join(f"{a} + {b} periods" for a, b in DELAYS) + " |")
    print("| --- |" + " --- |" * len(DELAYS))
    for name, c, feed in rows:
        res = run(c, feed)
        cells = [f"{min(r):.4f}-{max(r):.4f} m" for r in res]
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
