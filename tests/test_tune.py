"""``runway-nav tune``: Optuna over cached lines; two workers sharing a PostgreSQL study."""

import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from tools.cli import main
from tools.process import ProcessConfig, load_config
from tools.sim.log import write_simulation
from tools.sim.scenario import Scenario
from tools.sim.simulator import simulate
from tools.tune import SearchSpace, evaluate, prepare_log

_RUNWAY = ["--runway-length", "3000", "--runway-width", "45"]


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    sim = simulate(Scenario(seed=9).replace(approach={"start_distance_m": 1500.0,
                                                      "duration_s": 8.0}))
    path = tmp_path_factory.mktemp("tune") / "approach.mcap"
    write_simulation(sim, path, images="none")
    return path


def _config():
    return load_config(None).__class__(runway=ProcessConfig().runway.__class__(3000.0, 45.0))


def test_objectives_prefer_the_true_noise(log, tmp_path):
    """The innovation likelihood, which needs no truth, is better at the simulator's noise than
    at a noise ten times too large or too small; so is the NEES objective."""
    prepared = prepare_log(log, _config(), tmp_path)
    again = prepare_log(log, _config(), tmp_path)  # from the cache
    assert again.lines[5].left.coeffs.tolist() == prepared.lines[5].left.coeffs.tolist()
    base = _config().filter
    for objective in ("nll", "nees"):
        scores = {s: evaluate([prepared], base.replace(line_noise_scale=s), objective)
                  for s in (0.1, 1.0, 10.0)}
        assert scores[1.0] < scores[0.1] and scores[1.0] < scores[10.0], (objective, scores)


def test_the_line_cache_is_keyed_by_every_key_that_changes_the_lines(log):
    """Tuning reuses a log's cached lines only when nothing that detects them has changed."""
    from dataclasses import replace

    from tools.tune import _cache_key

    base = _config()
    keys = {_cache_key(log, c) for c in (
        base, replace(base, acquisition_min_match=0.0), replace(base, acquisition_range_m=1800.0),
        replace(base, guided_pass=False), replace(base, single_pass=False),
        replace(base, single_pass=False, track_back=True),
        replace(base, filter=base.filter.replace(noise_scale=2.0)))}
    assert len(keys) == 7 and _cache_key(log, _config()) == _cache_key(log, base)


def test_tune_on_sqlite_writes_a_config_process_accepts(log, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["tune", str(log), *_RUNWAY, "--trials", "4", "--out", str(out),
                 "--storage", f"sqlite:///{tmp_path / 's.db'}"]) == 0
    assert "best nll" in capsys.readouterr().out
    best = load_config(out / "best.toml")
    assert best.runway.length_m == 3000.0 and 0.3 <= best.filter.noise_scale <= 3.0
    assert (out / "search.png").stat().st_size > 0
    assert len((out / "trials.csv").read_text().splitlines()) == 1 + 4
    # resumed: the same study gets four more
    assert main(["tune", str(log), *_RUNWAY, "--trials", "4", "--out", str(out),
                 "--storage", f"sqlite:///{tmp_path / 's.db'}"]) == 0
    assert len((out / "trials.csv").read_text().splitlines()) == 1 + 8


def test_a_bad_storage_url_is_one_clear_line(log, tmp_path, capsys):
    assert main(["tune", str(log), *_RUNWAY, "--storage", "nosuchdb://x/y", "--out",
                 str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--storage" in err[0] and "cannot open" in err[0]


def test_search_space_round_trips_its_parameters():
    params = {"noise_scale": 1.5, "bias_scale": 2.0, "line_noise_scale": 0.8,
              "gate_miss_log10": -4.0, "latency_s": 0.01}
    cfg = SearchSpace.apply(params, ProcessConfig().filter)
    assert cfg.noise_scale == 1.5 and np.isclose(cfg.gate_probability, 0.9999)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def postgres(tmp_path):
    """A PostgreSQL server of our own in a temporary folder, on a Unix socket there; as the
    ``postgres`` user when we are root (the server refuses to run as root)."""
    initdb, pg_ctl = shutil.which("initdb"), shutil.which("pg_ctl")
    if initdb is None or pg_ctl is None:
        pytest.skip("no PostgreSQL server binaries (initdb, pg_ctl) on this machine")
    pytest.importorskip("psycopg2", reason="psycopg2 (the postgres extra) is not installed")
    # pytest's temporary folders are private to root; the server's user must reach its own
    root = Path(tempfile.mkdtemp(prefix="runway-nav-pg-"))
    as_user: list[str] = []
    if os.geteuid() == 0:
        if shutil.which("runuser") is None:
            pytest.skip("running as root without runuser: cannot start PostgreSQL as postgres")
        shutil.chown(root, "postgres")
        as_user = ["runuser", "-u", "postgres", "--"]
    data, port = root / "data", _free_port()
    subprocess.run([*as_user, initdb, "-D", str(data), "-A", "trust", "-U", "postgres"],
                   check=True, capture_output=True)
    subprocess.run([*as_user, pg_ctl, "-D", str(data), "-w", "-l", str(root / "log"), "-o",
                    f"-k {root} -p {port} -c listen_addresses=''", "start"], check=True,
                   capture_output=True)
    try:
        subprocess.run([shutil.which("createdb") or "createdb", "-h", str(root), "-p", str(port),
                        "-U", "postgres", "tune"], check=True, capture_output=True)
        yield f"postgresql+psycopg2://postgres@/tune?host={root}&port={port}"
    finally:
        subprocess.run([*as_user, pg_ctl, "-D", str(data), "-m", "immediate", "stop"],
                       capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


def test_two_workers_share_one_postgresql_study(log, tmp_path, postgres):
    """Two `runway-nav tune` processes (as on two machines) on one study: all their trials in it."""
    cmd = [sys.executable, "-m", "tools.cli", "tune", str(log), *_RUNWAY, "--storage", postgres,
           "--study", "shared", "--trials", "3"]
    workers = [subprocess.Popen([*cmd, "--out", str(tmp_path / f"w{i}"), "--seed", str(i)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for i in range(2)]
    for w in workers:
        _, err = w.communicate(timeout=300)
        assert w.returncode == 0, err
    import optuna

    study = optuna.load_study(study_name="shared", storage=postgres)
    assert len([t for t in study.trials if t.state.name == "COMPLETE"]) == 6
