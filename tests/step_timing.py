"""The controller step's time, to compare two checkouts side by side (issue 11's must-hold):

    for t in OLD NEW OLD NEW; do PYTHONPATH=$t python NEW/tests/step_timing.py; done

(this file from the new tree, the package from each in turn, on a quiet machine).
``simulate`` on the paper's path for 10 s per preset, every yaw bin's QP built before the
clock runs (a bin built mid-flight is a start-up cost, not a step's), the first second left
out; prints the median and p99 in microseconds per preset as JSON. Only APIs both trees have
(Controller, simulate)."""

import json
import math
import sys

import numpy as np

from roam_mav.config import load_config
from roam_mav.controller import Controller
from roam_mav.paths import make_path
from roam_mav.sim import simulate


def main(presets=("attitude", "tuned")) -> dict:
    out = {}
    for preset in presets:
        cfg = load_config(preset)
        ctrl = Controller(cfg, "roam", make_path(cfg.reference))
        w = math.radians(cfg.mpc.yaw_bin_deg)
        n = int(math.ceil(math.pi / w))
        for k in range(-n - 2, n + 3):
            ctrl.mpc.problem_for_yaw(k * w)
        r = simulate(cfg, "roam", duration_s=10.0, controller=ctrl)
        s = np.asarray(r.step_s)[int(round(1.0 / cfg.mpc.ts_s)):] * 1e6
        out[preset] = {"median_us": round(float(np.median(s)), 1),
                       "p99_us": round(float(np.percentile(s, 99)), 1)}
    return out


if __name__ == "__main__":
    print(json.dumps(main(tuple(sys.argv[1:]) or ("attitude", "tuned"))))
