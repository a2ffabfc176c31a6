"""The cost of a reference message in the service's receive path, without sockets: a
TRAJECTORY_REPRESENTATION_WAYPOINTS (5 points) decoded, spliced, governed and the MPC's horizon
evaluated, against a SET_POSITION_TARGET_LOCAL_NED (docs/references.md; the figures:
docs/benchmarks.md, "The streamed figure-eight").

    PYTHONPATH=. python tests/trajectory_timing.py
"""

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from test_targets import IGN_ACC, YAW_IGN, YAW_RATE_IGN, msg  # noqa: E402
from test_targets import engaged as tengaged  # noqa: E402
from test_targets import make as tmake  # noqa: E402
from test_trajectory import circle_chunk, engaged, make  # noqa: E402

from roam_mav.reference.governor import warm_up  # noqa: E402

warm_up()


def bench(ri, mk, x):
    ts = []
    for k in range(400):
        t_s = 100.0 + 0.1 * k
        m = mk(t_s)
        t0 = time.perf_counter()
        p = ri.on_target(m, x, t_s)
        p.eval(np.array([0.1 * k + 0.02 * j for j in range(51)]))  # the MPC's horizon
        ts.append(time.perf_counter() - t0)
    return f"median {np.median(ts) * 1e3:.3f} ms, p99 {np.percentile(ts, 99) * 1e3:.3f} ms"


ri = make()
_, x = engaged(ri)
print("TRAJECTORY_REPRESENTATION_WAYPOINTS (5 points) decoded, spliced, governed, horizon:",
      bench(ri, circle_chunk, x))
ri = tmake()
_, x = tengaged(ri)
print("SET_POSITION_TARGET_LOCAL_NED decoded, governed, horizon:",
      bench(ri, lambda t: msg((0.05 * (t - 100), 0, -2), (0.5, 0, 0),
                              mask=IGN_ACC | YAW_IGN | YAW_RATE_IGN), x))
