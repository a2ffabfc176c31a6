"""roam-sitl --autopilot ardupilot as a separate process over real UDP (lockstep): ArduPilot
Copter's face (sitl/arducopter.py) on the same plant: identity, modes, arming and takeoff,
SET_ATTITUDE_TARGET as GUIDED reads it, GUID_OPTIONS, GUID_TIMEOUT, its parameters."""

from __future__ import annotations

import math

import pytest

from roam_mav import modes
from roam_mav.frames import euler_from_quat, quat_from_euler
from roam_mav.harness.sitlproc import Client
from sitl.params import APM_PARAMS

ACCEPTED, FAILED = 0, 4
# the custom modes, from the one mode table
STABILIZE, GUIDED, LOITER, RTL, LAND, BRAKE, GUIDED_NOGPS = (
    modes.by_name(modes.ARDUPILOT, n).custom_mode
    for n in ("STABILIZE", "GUIDED", "LOITER", "RTL", "LAND", "BRAKE", "GUIDED_NOGPS"))
FAST = ("--set", "timing.lockstep_timeout_s=0.005")  # sim time runs fast without setpoints


@pytest.fixture
def start(sitl_start):
    """The SITL with ArduPilot Copter's face (tests/conftest.py's sitl_start)."""
    return lambda *args: sitl_start("--autopilot", "ardupilot", *FAST, *args)


def t_s(c: Client) -> float:
    return c.last["LOCAL_POSITION_NED"].time_boot_ms / 1000.0


def z(c: Client) -> float:
    return c.last["LOCAL_POSITION_NED"].z


def mode_is(c: Client, number: int, timeout=5.0):
    n0 = c.counts["HEARTBEAT"]
    c.wait(lambda: c.counts["HEARTBEAT"] > n0 and c.last["HEARTBEAT"].custom_mode == number,
           timeout, f"a HEARTBEAT in mode {number}")
    return c.last["HEARTBEAT"]


def stream(c: Client, periods: int, q=(1.0, 0.0, 0.0, 0.0), thrust=0.5, mask=7, rates=(0, 0, 0),
           on_period=None):
    """Lockstep: one SET_ATTITUDE_TARGET per LOCAL_POSITION_NED, ``periods`` times."""
    sent = {"n": 0}

    def on_lpn(m):
        if sent["n"] < periods:
            c.mav.set_attitude_target_send(m.time_boot_ms, 1, 1, mask, list(q), *rates, thrust)
            sent["n"] += 1
            if on_period:
                on_period(m)

    c.handlers["LOCAL_POSITION_NED"] = on_lpn
    c.mav.set_attitude_target_send(0, 1, 1, mask, list(q), *rates, thrust)
    try:
        c.wait(lambda: sent["n"] >= periods, 10 + periods * 0.06, f"{periods} lockstep periods")
    finally:
        c.handlers.pop("LOCAL_POSITION_NED", None)


def roll(c: Client) -> float:
    return c.last["ATTITUDE"].roll


def takeoff(c: Client, h=2.5):
    assert c.command(176, 1, GUIDED).result == ACCEPTED
    assert c.command(400, 1).result == ACCEPTED
    assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, h).result == ACCEPTED
    c.wait(lambda: z(c) < -(h - 0.15), 20, "the takeoff height")
    c.pump(1.0)  # settle
    assert abs(z(c) + h) < 0.2
    return mode_is(c, GUIDED)


def test_identity_modes_arming_and_takeoff_as_arducopter(start):
    c, p = start()
    hb = c.last["HEARTBEAT"]
    assert (hb.autopilot, hb.type, hb.custom_mode) == (3, 2, STABILIZE)  # ARDUPILOTMEGA, quad
    assert hb.base_mode & 1 and not hb.base_mode & 128
    c.wait(lambda: "LOCAL_POSITION_NED" in c.last, 5, "telemetry")
    assert c.command(512, 148).result == ACCEPTED                          # AUTOPILOT_VERSION
    av = c.wait(lambda: c.last.get("AUTOPILOT_VERSION"), 3, "AUTOPILOT_VERSION")
    assert av.capabilities & 131072 and not av.capabilities & 16       # C cast, not byte-wise
    assert av.flight_sw_version >> 24 == 4
    # modes it does not fly: refused, FAILED, a STATUSTEXT as ArduPilot words it
    for number, text in ((RTL, "Mode change to RTL failed"), (99, "No such mode 99"),
                         (STABILIZE, "Mode change to STABILIZE failed")):
        n = len(c.texts)
        assert c.command(176, 1, number).result == FAILED
        c.wait(lambda t=text, n=n: any(t in x for x in c.texts[n:]), 3, text)
    # takeoff only armed, only in GUIDED
    assert c.command(22, 0, 0, 0, 0, 0, 0, 2.5).result == FAILED
    assert c.command(176, 1, LAND).result == ACCEPTED
    n = len(c.texts)
    assert c.command(400, 1).result == FAILED                              # LAND: not armable
    c.wait(lambda: any("Arm: Mode not armable" in x for x in c.texts[n:]), 3, "the arming text")
    assert c.command(176, 1, LOITER).result == ACCEPTED
    assert c.command(400, 1).result == ACCEPTED
    assert c.command(22, 0, 0, 0, 0, 0, 0, 2.5).result == FAILED           # not in GUIDED
    c.pump(1.0)
    assert z(c) > -0.05                                                    # LOITER: no stick, idle
    assert c.command(400, 0).result == ACCEPTED
    hb = takeoff(c)
    assert hb.base_mode & 128 and hb.base_mode & 8                        # armed, position control
    assert c.command(22, 0, 0, 0, 0, 0, 0, 2.5).result == FAILED           # already flying
    assert c.command(400, 0).result == FAILED                              # disarm in the air
    for number in (LOITER, BRAKE, GUIDED_NOGPS, LAND):
        assert c.command(176, 1, number).result == ACCEPTED
        mode_is(c, number)
    c.wait(lambda: not c.last["HEARTBEAT"].base_mode & 128, 30, "landing and the auto disarm")
    assert z(c) > -0.05


def test_a_mode_change_is_told_by_a_heartbeat_at_once(start):
    """As ArduCopter's set_mode: a HEARTBEAT in the new mode right after the change (with its
    ACK), not at the next 1 Hz one, so a companion sees a pilot's switch within the period."""
    c, _p = start()
    c.wait(lambda: "LOCAL_POSITION_NED" in c.last, 5, "telemetry")
    for number in (GUIDED, LOITER, GUIDED_NOGPS, LOITER):
        c.pump(0.3)  # away from the last periodic heartbeat
        c.record, c.log = True, []
        assert c.command(176, 1, number).result == ACCEPTED
        c.wait(lambda n=number: any(t == "HEARTBEAT" and m.custom_mode == n for t, m in c.log), 3,
               f"a HEARTBEAT in mode {number}")
        c.record = False
        hb_at = next(i for i, (t, m) in enumerate(c.log) if t == "HEARTBEAT" and m.custom_mode == number)
        periods = [m.time_boot_ms for t, m in c.log[:hb_at] if t == "LOCAL_POSITION_NED"]
        assert len(set(periods)) <= 1, f"mode {number} told {len(set(periods))} periods late"


def test_attitude_targets_as_guided_reads_them(start):
    c, _p = start()
    c.wait(lambda: "ATTITUDE" in c.last, 5, "telemetry")
    takeoff(c)
    tilt = quat_from_euler(0.3, 0.0, 0.0)
    # GUIDED (position): an attitude target switches it to angle control (GUIDED still)
    assert c.command(176, 1, LOITER).result == ACCEPTED
    mode_is(c, LOITER)
    stream(c, 25, q=tilt)                                                  # LOITER: ignored
    assert abs(roll(c)) < 0.05
    assert c.command(176, 1, GUIDED_NOGPS).result == ACCEPTED
    z0 = z(c)
    stream(c, 50, thrust=0.5)                                              # climb rate 0: holds
    assert abs(z(c) - z0) < 0.1
    # ignored: the quaternion off unit by more than 1e-3, some rates only, thrust ignored
    n_rej = len(c.texts)
    bad_q = (1.002, 0.3, 0.0, 0.0)
    for q, mask in ((bad_q, 7), (tilt, 1), (tilt, 64)):  # each > 1 s: one STATUSTEXT each
        stream(c, 60, q=q, mask=mask)
    assert abs(roll(c)) < 0.05
    rejected = " | ".join(c.texts[n_rej:])
    for what in ("q: not a unit", "type_mask: 1: some b", "type_mask: 64: thrus"):
        assert what in rejected, rejected
    stream(c, 25, q=tilt)                                                  # a good one: flown
    assert roll(c) == pytest.approx(0.3, abs=0.05)
    # body rates beside the attitude are feed-forward: a roll rate tilts it past the target
    rolls = []
    stream(c, 10, q=tilt, mask=0, rates=(2.0, 0.0, 0.0), on_period=lambda m: rolls.append(roll(c)))
    assert max(rolls) > 0.3 + 0.1
    stream(c, 50, thrust=0.5)
    # thrust is a climb rate while GUID_OPTIONS bit 3 is clear: 0.3 descends at 0.4 m/s
    z0, t0 = z(c), t_s(c)
    stream(c, 25, thrust=0.3)
    rate_climb = (z(c) - z0) / (t_s(c) - t0)
    stream(c, 50, thrust=0.3)
    assert c.last["LOCAL_POSITION_NED"].vz == pytest.approx(0.4, abs=0.05)  # steady
    stream(c, 50, thrust=0.5)
    # bit 3 set: 0.3 is 0.3 of full thrust, under the weight: it falls, accelerating
    values = {}
    c.handlers["PARAM_VALUE"] = lambda m: values.__setitem__(m.param_id, m)
    c.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8.0, 6)
    c.wait(lambda: "GUID_OPTIONS" in values, 3, "PARAM_VALUE GUID_OPTIONS")
    assert values["GUID_OPTIONS"].param_value == 8.0
    z0, t0 = z(c), t_s(c)
    stream(c, 20, thrust=0.3)
    rate_thrust = (z(c) - z0) / (t_s(c) - t0)
    assert rate_thrust > 2.0 * rate_climb, (rate_thrust, rate_climb)
    # the hover thrust keeps the speed it fell at (thrust, no altitude control), 0.5 of the
    # climb-rate stick would have held the altitude
    stream(c, 5, thrust=0.5)
    vz1 = c.last["LOCAL_POSITION_NED"].vz
    stream(c, 10, thrust=0.5)
    assert vz1 > 1.0 and abs(c.last["LOCAL_POSITION_NED"].vz - vz1) < 0.15


def test_guid_timeout_levels_and_holds_the_altitude(start):
    c, _p = start()
    c.wait(lambda: "ATTITUDE" in c.last, 5, "telemetry")
    takeoff(c)
    assert c.command(176, 1, GUIDED_NOGPS).result == ACCEPTED
    mode_is(c, GUIDED_NOGPS)
    stream(c, 50, q=quat_from_euler(0.15, 0.0, 0.0), thrust=0.5)
    assert roll(c) == pytest.approx(0.15, abs=0.04)
    t_stop, z_stop = t_s(c), z(c)
    seen = []
    c.handlers["ATTITUDE"] = lambda m: seen.append((m.time_boot_ms / 1000.0 - t_stop, m.roll))
    c.handlers["LOCAL_POSITION_NED"] = lambda m: seen.append((m.time_boot_ms / 1000.0 - t_stop, None, m.z))
    c.wait(lambda: seen and seen[-1][0] > 6.0, 60, "6 s without a setpoint")
    rolls = [(t, r) for t, r, *_ in seen if r is not None]
    # the last target is held until GUID_TIMEOUT (3 s), then it levels
    assert all(abs(r - 0.15) < 0.05 for t, r in rolls if 0.1 < t < 2.9)
    assert all(abs(r) < 0.03 for t, r in rolls if t > 3.5)
    zs = [zz for t, r, *rest in seen if r is None for zz in rest]
    assert max(abs(v - z_stop) for v in zs) < 0.3                          # altitude held
    assert c.last["HEARTBEAT"].custom_mode == GUIDED_NOGPS                 # no mode change


def test_parameters_under_ardupilot_names(start):
    c, _p = start()
    values = {}
    c.handlers["PARAM_VALUE"] = lambda m: values.__setitem__(m.param_id, m)
    c.mav.param_request_list_send(1, 1)
    c.wait(lambda: len(values) == len(APM_PARAMS), 3, f"{len(APM_PARAMS)} PARAM_VALUEs")
    for name in ("GUID_OPTIONS", "GUID_TIMEOUT", "MOT_THST_HOVER", "MOT_THST_EXPO", "ATC_ANG_RLL_P",
                 "ATC_ANG_PIT_P", "ATC_ANG_YAW_P", *(f"ATC_RAT_{a}_{g}" for a in ("RLL", "PIT", "YAW")
                                                    for g in "PID")):
        assert name in values
    assert values["GUID_OPTIONS"].param_value == 0.0 and values["GUID_OPTIONS"].param_type == 6
    assert values["GUID_TIMEOUT"].param_value == pytest.approx(3.0)
    assert values["MOT_THST_HOVER"].param_value == pytest.approx(0.65 * 9.81 / 12.75, rel=1e-6)
    assert values["ATC_ANG_RLL_P"].param_value == pytest.approx(6.5)
    assert values["ATC_RAT_PIT_I"].param_value == pytest.approx(10.0)
    assert values["PILOT_SPEED_UP"].param_value == 150.0                  # cm/s, as ArduPilot
    values.clear()
    c.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 5.0, 9)
    c.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8.0, 6)
    c.mav.param_set_send(1, 1, b"ATC_ANG_RLL_P", 3.0, 9)                  # read-only: unchanged
    c.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8.5, 6)                   # not an integer: refused
    c.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, 9)                  # ignored
    c.wait(lambda: {"GUID_TIMEOUT", "GUID_OPTIONS", "ATC_ANG_RLL_P"} <= set(values), 3, "PARAM_VALUEs")
    c.pump(0.3)
    assert values["GUID_TIMEOUT"].param_value == pytest.approx(5.0)
    assert values["GUID_OPTIONS"].param_value == 8.0
    assert values["ATC_ANG_RLL_P"].param_value == pytest.approx(6.5)
    assert "NO_SUCH_PARAM" not in values
    assert any("read-only" in t for t in c.texts) and any("GUID_OPTIONS: invalid" in t for t in c.texts)


def test_the_faces_differ_only_through_the_table():
    """The SITL's faces and the service's autopilot read one table (roam_mav.modes.FACES)."""
    from roam_mav.service.autopilot import Autopilot
    from sitl.arducopter import ArduCopter
    from sitl.config import load_sitl_config
    from sitl.vehicle import Vehicle, make_vehicle

    apm = modes.FACES[modes.ARDUPILOT]
    assert Autopilot("ardupilot").face is apm and ArduCopter.face is apm
    assert Vehicle.face is modes.FACES[modes.PX4]
    assert {m.name for m in apm.flown} == {"GUIDED", "GUIDED_NOGPS", "LOITER", "BRAKE", "LAND"}
    cfg = load_sitl_config("configs/sitl_calm.toml", {"autopilot": {"kind": "ardupilot"}})
    assert isinstance(make_vehicle(cfg), ArduCopter)
    with pytest.raises(ValueError, match="make_vehicle"):
        Vehicle(cfg)
    assert euler_from_quat(quat_from_euler(0.1, 0.0, 0.0))[0] == pytest.approx(0.1)
