"""A training run never overwrites a shipped checkpoint unless told to (issue 11, defect 7)."""

from __future__ import annotations

import hashlib
import json
import shutil

import pytest

from roam_mav.config import load_config
from roam_mav.warmstart import train as train_mod
from roam_mav.warmstart.checkpoint import DATA_DIR, SHIPPED, read_checkpoint
from roam_mav.warmstart.train import default_out, is_shipped
from roam_mav.warmstart.train import main as train_main

TINY = ["--steps", "200", "--rounds", "2", "--directions", "6", "--episodes", "1",
        "--hidden", "32", "32", "--quiet"]


def _write_cfg(path, base):
    """A small variant of a preset (short horizons: the tiny training takes seconds)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'base = "{base}"\n[mpc]\nprediction_horizon = 20\ncontrol_horizon = 5\n')
    return path


def _sha(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture
def fake_data_dir(tmp_path, monkeypatch):
    """The shipped checkpoints copied to a temporary roam_mav/data, so that a regression
    overwrites copies, never the real files."""
    d = tmp_path / "pkg_data"
    d.mkdir()
    for f in SHIPPED.values():
        shutil.copy(DATA_DIR / f, d / f)
    monkeypatch.setattr(train_mod, "DATA_DIR", d)
    return d


def test_default_out_is_never_a_shipped_checkpoint(tmp_path, fake_data_dir):
    for preset in SHIPPED:
        out = default_out(load_config(preset))
        assert out == train_mod.DEFAULT_OUT_DIR / f"policy_{preset}.pt"
        assert not is_shipped(out) and is_shipped(fake_data_dir / SHIPPED[preset])


def test_train_without_out_keeps_the_shipped_checkpoint(tmp_path, fake_data_dir, monkeypatch,
                                                        capsys):
    """`roam-mav train --config some/dir/tuned.toml` (a config named like a preset) writes to
    ./out/train/policy_tuned.pt and says so; roam_mav/data/policy_tuned.pt is left alone."""
    real = {f: _sha(DATA_DIR / f) for f in SHIPPED.values()}
    copies = {f: _sha(fake_data_dir / f) for f in SHIPPED.values()}
    cfg = _write_cfg(tmp_path / "some" / "dir" / "tuned.toml", "tuned")
    monkeypatch.chdir(tmp_path)
    assert train_main(["--config", "some/dir/tuned.toml", *TINY]) == 0
    want = (tmp_path / "out" / "train" / "policy_tuned.pt").resolve()
    assert want.is_file() and read_checkpoint(want)["config_name"] == "tuned"
    cap = capsys.readouterr()
    assert f"wrote {want}" in cap.err
    assert json.loads(cap.out)["checkpoint"] == str(want)
    assert {f: _sha(fake_data_dir / f) for f in SHIPPED.values()} == copies
    assert {f: _sha(DATA_DIR / f) for f in SHIPPED.values()} == real
    assert cfg.is_file()


def test_explicit_out_may_replace_a_shipped_checkpoint(tmp_path, fake_data_dir, capsys):
    target = fake_data_dir / SHIPPED["tuned"]
    before = _sha(target)
    cfg = _write_cfg(tmp_path / "tuned.toml", "tuned")
    assert train_main(["--config", str(cfg), "--out", str(target), *TINY]) == 0
    assert _sha(target) != before
    assert "replaced a shipped checkpoint" in capsys.readouterr().err
