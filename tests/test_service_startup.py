"""Start-up errors of ``roam-mav run`` and ``roam-mav analyze``: each bad setting is one line on
stderr naming the flag, key or file and what is wrong, exit status 2, no traceback, no hang.

Every case runs the real CLI as a subprocess (``python -m roam_mav.cli``). "Unreadable" needs a
process that the file's mode keeps out: as root (the CI) that process is root without
CAP_DAC_OVERRIDE / CAP_DAC_READ_SEARCH (dropped from its bounding set before exec), for which
a mode-000 file is unreadable as for anyone else; as another user, mode 000 is enough.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PR_CAPBSET_DROP = 24
CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH, CAP_SETPCAP = 1, 2, 8
KEY_HEX = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"


def _drop_dac():  # runs in the child between fork and exec
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def _can_drop_dac() -> bool:
    try:
        status = Path("/proc/self/status").read_text()
    except OSError:
        return False
    eff = next((int(line.split()[1], 16) for line in status.splitlines() if line.startswith("CapEff:")), 0)
    return bool(eff & (1 << CAP_SETPCAP))


@pytest.fixture
def unprivileged():
    """preexec_fn for a child that file modes apply to (None when we are not root)."""
    if os.geteuid() != 0:
        return None
    if not _can_drop_dac():
        pytest.skip("running as root without CAP_SETPCAP: cannot start a process for which a "
                    "mode-000 file is unreadable (tested where the capability exists)")
    return _drop_dac


def cli(*args, tmp_path, timeout=60, preexec_fn=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for v in ("NOTIFY_SOCKET", "LOGS_DIRECTORY", "STATE_DIRECTORY"):
        env.pop(v, None)
    return subprocess.run([sys.executable, "-m", "roam_mav.cli", *args], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=timeout, preexec_fn=preexec_fn)


def run(*args, tmp_path, **kw):
    """``roam-mav run`` with a free port and a log dir in tmp_path unless the args say otherwise;
    ``--max-wall-s`` bounds a run that wrongly starts."""
    a = list(args)
    if "--connect" not in a:
        a += ["--connect", "udpin:127.0.0.1:0"]
    if "--log-dir" not in a:
        a += ["--log-dir", str(tmp_path / "tlogs")]
    return cli("run", *a, "--max-wall-s", "3", tmp_path=tmp_path, **kw)


def one_line_error(r, *needles) -> str:
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def config_with_key(tmp_path, key_file) -> Path:
    p = tmp_path / "svc.toml"
    p.write_text(f'base = "service"\n[signing]\nkey_file = "{key_file}"\n')
    return p


# -- the signing key ---------------------------------------------------------------------------
def test_key_file_that_is_a_directory(tmp_path):
    d = tmp_path / "keydir"
    d.mkdir(mode=0o700)
    d.chmod(0o700)  # not the mode check: the kind of file is the error
    r = run("--config", str(config_with_key(tmp_path, d)), tmp_path=tmp_path)
    one_line_error(r, "signing.key_file", str(d), "is a directory", str(tmp_path / "svc.toml"))


def test_key_file_unreadable_by_the_service_user(tmp_path, unprivileged):
    k = tmp_path / "key"
    k.write_text(KEY_HEX)
    k.chmod(0o000)
    r = run("--config", str(config_with_key(tmp_path, k)), tmp_path=tmp_path, preexec_fn=unprivileged)
    one_line_error(r, "signing.key_file", str(k), "Permission denied", "runs as user")


def test_key_file_that_is_a_fifo_is_refused_without_blocking(tmp_path):
    f = tmp_path / "keyfifo"
    os.mkfifo(f, 0o600)
    # a blocking open or read of a FIFO without a writer never returns: the timeout is the test
    r = run("--config", str(config_with_key(tmp_path, f)), tmp_path=tmp_path, timeout=45)
    one_line_error(r, "signing.key_file", str(f), "FIFO")


def test_key_of_64_characters_that_are_not_hex(tmp_path):
    bad = KEY_HEX[:20] + "g" + KEY_HEX[21:]
    k = tmp_path / "key"
    k.write_text(bad + "\n")
    k.chmod(0o600)
    r = run("--config", str(config_with_key(tmp_path, k)), tmp_path=tmp_path)
    line = one_line_error(r, "signing.key_file", "not all hex", "character 21", "'g'")
    assert "64 bytes" not in line and bad not in line and KEY_HEX[:20] not in line


def test_empty_key_file(tmp_path):
    k = tmp_path / "key"
    k.write_bytes(b"")
    k.chmod(0o600)
    r = run("--config", str(config_with_key(tmp_path, k)), tmp_path=tmp_path)
    one_line_error(r, "signing.key_file", str(k), "is empty")


# -- --config ----------------------------------------------------------------------------------
def test_config_that_is_a_directory(tmp_path):
    d = tmp_path / "conf.d"
    d.mkdir()
    r = run("--config", f"{d}{os.sep}", tmp_path=tmp_path)
    one_line_error(r, str(d), "is a directory")


def test_config_unreadable(tmp_path, unprivileged):
    p = tmp_path / "svc.toml"
    p.write_text('base = "service"\n')
    p.chmod(0o000)
    r = run("--config", str(p), tmp_path=tmp_path, preexec_fn=unprivileged)
    one_line_error(r, str(p), "cannot read the config file", "Permission denied")


def test_config_that_is_a_fifo_is_refused_without_blocking(tmp_path):
    f = tmp_path / "svc.toml"
    os.mkfifo(f, 0o600)
    r = run("--config", str(f), tmp_path=tmp_path, timeout=45)
    one_line_error(r, str(f), "not a regular file")


# -- --connect / link.connect ------------------------------------------------------------------
def test_connect_without_a_port(tmp_path):
    r = run("--connect", "udpin:notahost", tmp_path=tmp_path)
    one_line_error(r, "--connect", "'udpin:notahost'", "port is missing")


def test_connect_host_that_does_not_resolve(tmp_path):
    r = run("--connect", "udpin:notahost.invalid:14540", tmp_path=tmp_path)
    one_line_error(r, "--connect", "'udpin:notahost.invalid:14540'", "cannot resolve host")


def test_connect_port_out_of_range(tmp_path):
    r = run("--connect", "udpin:127.0.0.1:99999", tmp_path=tmp_path)
    one_line_error(r, "--connect", "'udpin:127.0.0.1:99999'", "port 99999 is out of range")


def test_link_connect_from_the_config_names_key_and_file(tmp_path):
    p = tmp_path / "svc.toml"
    p.write_text('base = "service"\n[link]\nconnect = "udpout:127.0.0.1:99999"\n')
    # no --connect: the config's value is checked
    r = cli("run", "--config", str(p), "--log-dir", str(tmp_path / "tlogs"), "--max-wall-s", "3",
            tmp_path=tmp_path)
    one_line_error(r, "link.connect", str(p), "port 99999 is out of range")


def test_serial_device_that_does_not_exist(tmp_path):
    dev = tmp_path / "ttyNOPE"
    r = run("--connect", f"{dev},921600", tmp_path=tmp_path)
    one_line_error(r, "--connect", str(dev), "No such file or directory")


# -- --log-dir ---------------------------------------------------------------------------------
def test_log_dir_below_a_regular_file(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    r = run("--log-dir", str(f / "tlogs"), tmp_path=tmp_path)
    one_line_error(r, "--log-dir", str(f / "tlogs"), "Not a directory")


def test_log_dir_not_writable(tmp_path, unprivileged):
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    r = run("--log-dir", str(d), tmp_path=tmp_path, preexec_fn=unprivileged)
    one_line_error(r, "--log-dir", str(d), "Permission denied")
    assert list(d.iterdir()) == []


# -- roam-mav analyze --------------------------------------------------------------------------
@pytest.fixture
def tiny_tlog(tmp_path):
    from pymavlink import mavutil

    from roam_mav.tlog import TlogWriter

    ml = mavutil.mavlink
    mav = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    with TlogWriter(tmp_path / "in", prefix="t") as w:
        for k in range(20):
            w.write(ml.MAVLink_heartbeat_message(ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_PX4, 0, 0,
                                                 ml.MAV_STATE_ACTIVE, 3).pack(mav),
                    t_us=1_700_000_000_000_000 + k * 1_000_000)
        return w.path


def test_analyze_out_that_cannot_be_written(tmp_path, tiny_tlog):
    f = tmp_path / "afile"
    f.write_text("x")
    r = cli("analyze", str(tiny_tlog), "--out", str(f / "report"), "--no-progress", tmp_path=tmp_path)
    one_line_error(r, "--out", str(f / "report"), "Not a directory")
    assert r.stdout == ""  # refused before the analysis


def test_analyze_out_not_writable(tmp_path, tiny_tlog, unprivileged):
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    r = cli("analyze", str(tiny_tlog), "--out", str(d), "--no-progress", tmp_path=tmp_path,
            preexec_fn=unprivileged)
    one_line_error(r, "--out", str(d), "Permission denied")


def test_analyze_json_that_is_a_directory(tmp_path, tiny_tlog):
    d = tmp_path / "jsondir"
    d.mkdir()
    r = cli("analyze", str(tiny_tlog), "--json", str(d), "--no-progress", tmp_path=tmp_path)
    one_line_error(r, "--json", str(d), "is a directory")


def test_analyze_json_below_a_regular_file(tmp_path, tiny_tlog):
    f = tmp_path / "afile"
    f.write_text("x")
    r = cli("analyze", str(tiny_tlog), "--json", str(f / "a.json"), "--no-progress", tmp_path=tmp_path)
    one_line_error(r, "--json", str(f / "a.json"), "not a directory")


def test_analyze_a_directory_is_not_called_missing(tmp_path):
    d = tmp_path / "flights"
    d.mkdir()
    r = cli("analyze", str(d), tmp_path=tmp_path)
    line = one_line_error(r, str(d), "is a directory")
    assert "no such file" not in line


def test_analyze_file_of_zero_bytes_is_not_called_text(tmp_path):
    p = tmp_path / "prealloc.tlog"
    p.write_bytes(bytes(4096))
    r = cli("analyze", str(p), tmp_path=tmp_path)
    line = one_line_error(r, str(p), "not a tlog", "all zero")
    assert "text" not in line


# -- the MPC's bounds against the setpoint clamps (issue 11, defect 5) ------------------------
@pytest.mark.parametrize("section, key", [("tilt_max_deg = 25.0", "setpoint.tilt_max_deg"),
                                          ("thrust_max = 0.8", "setpoint.thrust_max")])
def test_a_setpoint_clamp_that_cuts_the_mpc_bounds_is_refused(tmp_path, section, key):
    p = tmp_path / "svc.toml"
    p.write_text(f'base = "service"\n[setpoint]\n{section}\n')
    r = run("--config", str(p), tmp_path=tmp_path)
    one_line_error(r, key, "mpc.u_min/u_max", str(p))


def test_a_vehicle_the_mpc_bounds_exceed_is_refused(tmp_path):
    pre = tmp_path / "light.toml"
    pre.write_text('base = "attitude"\n[vehicle]\nthrust_max_n = 8.0\n')
    p = tmp_path / "svc.toml"
    p.write_text(f'base = "service"\ncontroller_preset = "{pre}"\n')
    r = run("--config", str(p), tmp_path=tmp_path)
    one_line_error(r, "mpc.u_max[0]", "vehicle.thrust_max_n", str(pre))


def test_a_torque_preset_is_refused_at_start_in_one_line(tmp_path):
    """Issue 11, deliverable 1: the torque bridge went; ``roam-mav run`` on a torque preset
    stops at start-up in one line naming the key, before any link opens."""
    p = tmp_path / "svc.toml"
    p.write_text('base = "service"\ncontroller_preset = "tuned"\n')
    r = run("--config", str(p), tmp_path=tmp_path)
    one_line_error(r, "controller_preset", 'mpc.input_model = "torque"', "attitude")
