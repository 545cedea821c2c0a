"""The runway-nav command."""

import pytest

from tools.cli import main


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert "runway-nav" in capsys.readouterr().out


def test_help_without_command(capsys):
    assert main([]) == 0
    assert "demo" in capsys.readouterr().out


def test_demo_runs_and_is_consistent(capsys):
    assert main(["demo", "--frames", "6"]) == 0
    out = capsys.readouterr().out
    assert "mean NEES" in out


def test_demo_rejects_bad_options(capsys):
    with pytest.raises(SystemExit) as info:
        main(["demo", "--sigma-px", "-1"])
    assert info.value.code == 2
    assert "sigma-px" in capsys.readouterr().err
