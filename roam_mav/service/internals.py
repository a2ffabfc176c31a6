"""The service's internals telemetry, without sockets (issue 11, deliverable 2): what one control
step tells the ground station and the tlog, as NAMED_VALUE_FLOAT and DEBUG_VECT (the names in
``roam_mav.telemetry``), through two send callables the caller gives (the link's).

    internals = Internals(ts)
    internals.send(out, source, x, t, t_s, latency_us=..., phase=..., loop_delay_s=...,
                   path=ctrl.path, nv=named_value_float_send, dv=debug_vect_send)

Each step: REF_NED (the reference now, local NED), the disturbance estimate (RM_DHL / RM_DHA),
the step's latency, QP solve time and iterations, the warm-start source, the QP outcome and the
phase. Every NPE_EVERY-th step also: the loop delay (RM_DELAYMS, -1 unmeasured) and the live
nearest-point error (RM_NPE: ``roam_mav.metrics.PathDistance`` against the reference flown from
3 s before to 1 s after now, the definition ``reproduce`` and ``analyze`` use), and with the
online hover-thrust estimate (``hover``) RM_HOVER: estimate, the value the thrust map uses,
its standard deviation.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .. import telemetry as tm
from ..frames import enu_to_ned
from ..metrics import PathDistance
from ..telemetry import QP_STATUS_OF_SOURCE as QP_CODES

NPE_WINDOW_S = (3.0, 1.0)  # live NPE: the reference polyline from t - 3 s to t + 1 s
NPE_EVERY = 5              # live NPE every 5th telemetry step
B_REF, B_DLIN, B_DANG = tm.REF_NED.encode(), tm.DHAT_LIN.encode(), tm.DHAT_ANG.encode()
B_STEP, B_SOLVE, B_ITERS = tm.STEP_US.encode(), tm.SOLVE_US.encode(), tm.ITERS.encode()
B_WS, B_QP, B_FS, B_NPE = (tm.WARM_START.encode(), tm.QP_STATUS.encode(), tm.FAILSAFE.encode(),
                           tm.NPE.encode())
B_DELAY, B_HOVER = tm.DELAY.encode(), tm.HOVER.encode()


class Internals:
    def __init__(self, ts: float):
        self.ts = ts
        self.ref_hist: deque = deque()
        self._keep = int(NPE_WINDOW_S[0] / ts) + 1
        self._ahead = ts * np.arange(1, int(NPE_WINDOW_S[1] / ts) + 1)
        self.npe_k = 0
        self.last_npe = float("nan")

    def reset(self) -> None:
        """A mission (re)starts: no reference history; the first step sends the NPE."""
        self.npe_k = NPE_EVERY - 1
        self.ref_hist.clear()

    def send(self, out, source: str, x: np.ndarray, t: float, t_s: float, *, latency_us: float,
             phase, loop_delay_s: float | None, path, nv, dv, hover=None) -> None:
        t_us = int(t_s * 1e6)
        t_ms = int(t_s * 1000) & 0xFFFFFFFF
        ref_enu = out.reference_now[:3]
        rn = enu_to_ned(ref_enu)
        dv(B_REF, t_us, rn[0], rn[1], rn[2])
        if out.d_hat is not None:
            d = out.d_hat
            dv(B_DLIN, t_us, d[0], d[1], d[2])
            dv(B_DANG, t_us, d[3], d[4], d[5])
        qp = out.qp
        nv(t_ms, B_STEP, float(latency_us))
        nv(t_ms, B_SOLVE, float(qp.solve_time_s * 1e6))
        nv(t_ms, B_ITERS, float(qp.iterations))
        nv(t_ms, B_WS, float(tm.WARM_START_CODES.get(out.warm_source, 0)))
        nv(t_ms, B_QP, float(QP_CODES.get(source, 2)))
        nv(t_ms, B_FS, float(tm.FAILSAFE_CODES[phase]))
        self.ref_hist.append(ref_enu)
        while len(self.ref_hist) > self._keep:
            self.ref_hist.popleft()
        self.npe_k += 1
        if self.npe_k >= NPE_EVERY:
            self.npe_k = 0
            nv(t_ms, B_DELAY, float(loop_delay_s * 1000.0) if loop_delay_s is not None else -1.0)
            if hover is not None:  # roam_mav.service.hover.HoverThrustEstimator
                dv(B_HOVER, t_us, float(hover.estimate), float(hover.used), float(hover.std))
            ahead = path.eval(t + self._ahead)[0]
            verts = np.vstack([np.array(self.ref_hist), ahead])
            self.last_npe = float(PathDistance(verts)(x[:3])[0])
            nv(t_ms, B_NPE, self.last_npe)
