"""The telemetry codes (roam_mav.telemetry): one IntEnum each, their labels the names the
service, the controller and the MPC use, their numbers those already in tlogs."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from roam_mav import telemetry as tm
from roam_mav.controller import WARM_SOURCES
from roam_mav.service.engagement import Phase

ROOT = Path(__file__).resolve().parents[1]


def test_wire_numbers_are_unchanged():
    assert {m.label: int(m) for m in tm.PhaseCode} == {
        "idle": 0, "priming": 1, "engaged": 2, "stale_state": 3, "pilot_override": 4, "stopped": 5}
    assert {m.label: int(m) for m in tm.WarmStart} == {"none": 0, "shift": 1, "policy": 2}
    assert {m.label: int(m) for m in tm.QpStatus} == {
        "solved": 0, "fallback_shift": 1, "fallback_unconstrained": 2}


def test_every_phase_has_a_code_and_every_code_a_phase():
    assert {p.value for p in Phase} == set(tm.FAILSAFE_CODES)
    for p in Phase:
        assert tm.FAILSAFE_CODES[p] is tm.PhaseCode.of(p.value)


def test_every_warm_start_the_controller_reports_has_a_code():
    # the step's source is none, shift or policy ("policy_then_shift" is a mode, not a source)
    assert set(WARM_SOURCES) - {"policy_then_shift"} == set(tm.WARM_START_CODES)


def test_every_mpc_solution_source_has_a_qp_code():
    sources = set(re.findall(r"MPCSolution\(.*?\"(\w+)\"", (ROOT / "roam_mav/mpc.py").read_text()))
    assert sources == set(tm.QP_STATUS_OF_SOURCE)
    assert {tm.QP_STATUS_OF_SOURCE[s].label for s in ("fallback_shift", "fallback_unconstrained")} == {
        "fallback_shift", "fallback_unconstrained"}


def test_a_bad_label_names_the_known_ones():
    with pytest.raises(ValueError, match="'engagd' is not a PhaseCode: one of idle, priming, engaged"):
        tm.PhaseCode.of("engagd")
    with pytest.raises(ValueError, match="not a WarmStart"):
        tm.WarmStart.of(None)
