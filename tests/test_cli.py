"""The runway-nav command."""

import os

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


def test_demo_processes_a_rendered_log_and_reports_against_truth(capsys, tmp_path):
    """The demo's whole path: rendered images in a log, detection, both filters, the report.
    Accuracy only: with detected lines the filter is overconfident (their edge bias of about
    0.15 px is the same in every frame; issue 9 keeps it open), which the NEES column shows."""
    path = tmp_path / "short.toml"
    path.write_text("[approach]\nstart_distance_m = 900.0\n")
    assert main(["demo", "--scenario", str(path), "--seed", "2", "--out", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("tightly coupled lines"))
    cross, along, height, *_ = (float(v) for v in row.split()[3:])
    assert cross < 0.2 and along < 4.0 and height < 0.4
    assert "vision only" in out and "smoothed" in out
    assert ("on 2 processes" in out) == (min(2, os.cpu_count() or 1) == 2)
    assert (tmp_path / "d" / "out" / "errors.png").exists()


def test_demo_rejects_bad_options(capsys):
    with pytest.raises(SystemExit) as info:
        main(["demo", "--seed", "many"])
    assert info.value.code == 2
    assert "--seed" in capsys.readouterr().err
    assert main(["demo", "--jobs", "0"]) == 2
    err = capsys.readouterr().err
    assert "--jobs must be at least 1" in err and "Traceback" not in err


def test_demo_bad_scenario_is_a_clear_error(capsys, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[imu]\ngrade = 'military'\n")
    assert main(["demo", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert "imu.grade" in err and "Traceback" not in err


def test_simulate_writes_a_readable_log(tmp_path, capsys):
    from data.mcap_reader import LogReader

    scenario = tmp_path / "s.toml"
    scenario.write_text("[approach]\nduration_s = 2.0\n")
    out = tmp_path / "sim.mcap"
    tum = tmp_path / "truth.tum"
    assert main(["simulate", "--scenario", str(scenario), "-o", str(out), "--images", "none",
                 "--tum", str(tum)]) == 0
    assert "wrote" in capsys.readouterr().out
    reader = LogReader(out, required=("imu", "camera_info", "runway_lines"))
    assert sum(1 for _ in reader) > 400 and reader.report.complete
    assert len(tum.read_text().splitlines()) == 401 + 1


def test_inspect_reports_streams_and_damage(tmp_path, capsys):
    from data.mcap_writer import LogWriter

    path = tmp_path / "log.mcap"
    with LogWriter(path, chunk_size=4096) as log:
        for i in range(600):
            log.imu("/imu", 1.0 + i * 0.005, "imu_link", [0, 0, 0], [0, 0, -9.8])
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/imu  [sensor_msgs/msg/Imu, cdr]  600 messages" in out and "200.00 Hz" in out
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:9000])
    assert main(["inspect", str(cut)]) == 1
    captured = capsys.readouterr()
    assert "INCOMPLETE" in captured.out and "truncated" in captured.err
    assert "Traceback" not in captured.err
    assert main(["inspect", str(path), "--topic", "imu=/nope"]) == 2
    assert "no topic '/nope'" in capsys.readouterr().err


def test_unwritable_output_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    scenario = tmp_path / "s.toml"
    scenario.write_text("[approach]\nduration_s = 0.5\n")
    assert main(["simulate", "--scenario", str(scenario), "--images", "none",
                 "-o", str(blocker / "sim.mcap")]) == 2
    err = capsys.readouterr().err
    assert "runway-nav: error:" in err and "Traceback" not in err
