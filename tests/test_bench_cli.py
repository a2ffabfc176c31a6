"""One ``roam-mav bench`` (issue 11, deliverable 7): every benchmark behind ``--suite``."""

from __future__ import annotations

import pytest

from roam_mav.harness import bench


def test_a_suite_runs_its_modules_command_line(capsys):
    assert bench.main(["--suite", "analyze", "--minutes", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "analysis wall time" in out and "npe_avg_m" in out


def test_the_help_lists_every_suite(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--help"])
    out = capsys.readouterr().out
    for name in ("controller", "faults", *bench.SUITES, "all"):
        assert f"--suite {name}" in out or name in out


def test_an_unknown_suite_is_refused(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--suite", "nope"])
    assert "invalid choice: 'nope'" in capsys.readouterr().err
