"""The service's internals telemetry without sockets (roam_mav.service.internals)."""

from __future__ import annotations

import numpy as np
import pytest

from roam_mav import telemetry as tm
from roam_mav.config import load_config
from roam_mav.controller import Controller
from roam_mav.metrics import PathDistance
from roam_mav.paths import make_path
from roam_mav.service.engagement import Phase
from roam_mav.service.internals import NPE_EVERY, Internals


def test_a_steps_internals_and_the_live_npe_every_fifth():
    cfg = load_config("attitude")
    ctrl = Controller(cfg, "roam", make_path(cfg.reference))
    it = Internals(ctrl.ts)
    it.reset()
    sent = []

    def nv(ms, name, value):
        sent.append(("nv", ms, name.decode(), value))

    def dv(name, us, a, b, c):
        sent.append(("dv", us, name.decode(), (a, b, c)))

    x = np.r_[0.05, 1.0, 0.0, np.zeros(9)]
    refs = []
    for k in range(2 * NPE_EVERY):
        out = ctrl.step(k * ctrl.ts, x)
        refs.append(out.reference_now[:3].copy())
        it.send(out, out.solution.source, x, k * ctrl.ts, 10.0 + k * ctrl.ts, latency_us=321.0,
                phase=Phase.ENGAGED, loop_delay_s=0.104, path=ctrl.path, nv=nv, dv=dv)
    names = [s[2] for s in sent]
    assert names.count(tm.REF_NED) == 2 * NPE_EVERY and names.count(tm.NPE) == 2  # first, 6th
    assert {s[3] for s in sent if s[2] == tm.STEP_US} == {321.0}
    assert {s[3] for s in sent if s[2] == tm.FAILSAFE} == {float(tm.FAILSAFE_CODES["engaged"])}
    assert [s[3] for s in sent if s[2] == tm.DELAY] == [pytest.approx(104.0)] * 2
    ref = next(s for s in sent if s[2] == tm.REF_NED)[3]
    e, n, u = refs[0]
    assert ref == pytest.approx((n, e, -u))  # local NED
    first = [s for s in sent if s[2] == tm.NPE][0]
    verts = np.vstack([refs[:1], ctrl.path.eval(0.0 + ctrl.ts * np.arange(1, 51))[0]])
    assert first[3] == pytest.approx(float(PathDistance(verts)(x[:3])[0]))
    assert it.last_npe == [s for s in sent if s[2] == tm.NPE][-1][3]
    assert first[1] == 10_000  # time_boot_ms of the state, not of the clock
