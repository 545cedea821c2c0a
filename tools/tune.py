"""``runway-nav tune``: the filter's noise parameters over one or many logs, with Optuna.

Each log is read and its lines detected once (:func:`prepare_log`, cached on disk next to the
study's output); a trial reruns only the filter with its parameters on every log and scores
them by one objective:

* ``nll``: the innovation negative log-likelihood (:meth:`fusion.results.UpdateLog.
  negative_log_likelihood`), which needs no ground truth, so it works on real logs;
* ``rmse``: position RMSE against the logs' ground truth (m, mean over logs and axes);
* ``nees``: how far the mean NEES of position, velocity and attitude are from 3, in
  ``|log(NEES / 3)|`` summed (needs ground truth).

The searched parameters (:class:`SearchSpace`): the IMU noise and bias scale factors, the line
(pixel) noise scale, the gate's miss probability and the camera latency. ``--storage`` is any
Optuna storage URL: a local SQLite file by default, so that a study resumes where it stopped; a
PostgreSQL URL lets workers on several machines share one study (``runway-nav tune --storage
postgresql://... --study NAME`` started on each). Trials run in ``--jobs`` local processes.
Writes ``best.toml`` (a config ``process`` accepts), ``search.png`` and ``trials.csv``.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import math
import multiprocessing
import pickle
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from data.atomic import atomic_text
from fusion.config import FilterConfig
from fusion.earth import EarthModel
from fusion.errors import FusionError
from fusion.measurements import CameraRig
from fusion.metrics import summarize
from fusion.pipeline import run_filter
from fusion.results import FilterResult
from tools.configfile import ConfigError, dump_toml
from tools.process import ProcessConfig, earth_model, filter_config
from vision.lines import RunwayLines
from vision.runway import Runway

Objective = Literal["nll", "rmse", "nees"]


@dataclass(frozen=True)
class SearchSpace:
    """Bounds of the searched parameters (log-uniform where the name says scale)."""

    noise_scale: tuple[float, float] = (0.3, 3.0)
    bias_scale: tuple[float, float] = (0.3, 10.0)
    line_noise_scale: tuple[float, float] = (0.5, 4.0)
    gate_miss_log10: tuple[float, float] = (-7.0, -2.0)  # log10(1 - gate_probability)
    latency_s: tuple[float, float] = (0.0, 0.05)

    def suggest(self, trial: Any, base: FilterConfig) -> FilterConfig:
        return base.replace(
            noise_scale=trial.suggest_float("noise_scale", *self.noise_scale, log=True),
            bias_scale=trial.suggest_float("bias_scale", *self.bias_scale, log=True),
            line_noise_scale=trial.suggest_float("line_noise_scale", *self.line_noise_scale,
                                                 log=True),
            gate_probability=1.0 - 10.0 ** trial.suggest_float("gate_miss_log10",
                                                               *self.gate_miss_log10),
            latency_s=trial.suggest_float("latency_s", *self.latency_s))

    @staticmethod
    def apply(params: dict[str, float], base: FilterConfig) -> FilterConfig:
        return base.replace(noise_scale=params["noise_scale"], bias_scale=params["bias_scale"],
                            line_noise_scale=params["line_noise_scale"],
                            gate_probability=1.0 - 10.0 ** params["gate_miss_log10"],
                            latency_s=params["latency_s"])


@dataclass
class TuningLog:
    """What a trial needs of one log: its IMU samples, frame stamps and lines (detected once),
    the camera rig, runway, Earth model and ground truth."""

    path: str
    imu: Any
    stamps: np.ndarray
    lines: list[RunwayLines | None]
    rig: CameraRig
    runway: Runway
    earth: EarthModel
    truth: Any
    lines_from: str = "log"  # FrameLines.source: detected lines' errors are correlated

    def run(self, config: FilterConfig) -> FilterResult:
        return run_filter(self.imu, self.stamps, self.lines, self.rig, self.runway, self.earth,
                          filter_config(config, self.lines_from))


def _cache_key(path: Path, config: ProcessConfig) -> str:
    """The log file as it is, the whole configuration (every key of it can change the lines:
    the detector's, the acquisition's range and stripes' check, the first pass's filter that
    guides the second) and the software's version."""
    from tools.cli import package_version

    stat = path.stat()
    text = repr((str(path.resolve()), stat.st_size, stat.st_mtime_ns, config, package_version()))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def prepare_log(path: str | Path, config: ProcessConfig, cache_dir: Path | None = None
                ) -> TuningLog:
    """Read ``path`` and find its lines (as ``process`` does: the log's own, or detection as
    its configuration sets it), once: the result is pickled in ``cache_dir`` under a key of the
    file's identity, the whole configuration and the software's version (:func:`_cache_key`)."""
    from data.mcap_reader import resolve_log_path

    path = resolve_log_path(path)
    cache = None if cache_dir is None else cache_dir / f"{path.stem}-{_cache_key(path, config)}.pkl"
    if cache is not None and cache.exists():
        with cache.open("rb") as fh:
            return pickle.load(fh)
    from tools.process import process_log

    runway = config.runway.build()
    res = process_log(path, dataclasses.replace(config, filter=config.filter.replace(smooth=True)))
    if res.rig is None:
        raise ConfigError(f"{path}: no camera model or mounting: nothing to tune on")
    log = res.log
    prepared = TuningLog(str(path), log.imu, log.frame_stamps, res.frames.lines, res.rig, runway,
                         earth_model(config.earth), log.truth, res.frames.source)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_suffix(".tmp")
        with tmp.open("wb") as fh:
            pickle.dump(prepared, fh)
        tmp.replace(cache)
    return prepared


def score(result: FilterResult, log: TuningLog, objective: Objective) -> float:
    """One log's objective (lower is better)."""
    if objective == "nll":
        return result.updates.negative_log_likelihood()
    if log.truth is None:
        raise ConfigError(f"{log.path}: objective {objective!r} needs ground truth; the log has "
                          "none (use --objective nll)")
    h = result.epochs
    keep = (h.t >= log.truth.t[0]) & (h.t <= log.truth.t[-1])
    if keep.sum() < 2:
        return math.inf
    from tools.process import history_subset

    m = summarize(history_subset(h, keep), log.truth)
    if objective == "rmse":
        return float(np.mean(m.rmse_position))
    return float(sum(abs(math.log(max(v, 1e-9) / 3.0))
                     for v in (m.nees_position, m.nees_velocity, m.nees_attitude)))


def evaluate(logs: list[TuningLog], config: FilterConfig, objective: Objective) -> float:
    """The mean objective over ``logs`` (``inf`` where the filter fails on one)."""
    values = []
    for log in logs:
        try:
            values.append(score(log.run(config), log, objective))
        except FusionError:
            return math.inf
    return float(np.mean(values))


@dataclass(frozen=True)
class TuneJob:
    paths: tuple[str, ...]
    config: ProcessConfig
    storage: str
    study: str
    objective: Objective
    trials: int  # per worker
    cache_dir: Path
    space: SearchSpace = SearchSpace()
    seed: int = 0


def _worker(job: TuneJob, worker: int) -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    logs = [prepare_log(p, job.config, job.cache_dir) for p in job.paths]
    sampler = optuna.samplers.TPESampler(seed=job.seed * 1000 + worker)
    study = optuna.load_study(study_name=job.study, storage=job.storage, sampler=sampler)

    def objective(trial) -> float:
        value = evaluate(logs, job.space.suggest(trial, job.config.filter), job.objective)
        return value if math.isfinite(value) else 1e12

    study.optimize(objective, n_trials=job.trials)


def open_study(storage: str, study: str, objective: Objective):
    """Create or load the study, with a clear error for a storage that cannot be opened."""
    import time

    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    for attempt in range(4):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return optuna.create_study(study_name=study, storage=storage,
                                           direction="minimize", load_if_exists=True,
                                           sampler=optuna.samplers.TPESampler(seed=0))
        except Exception as exc:  # SQLAlchemy's errors for URLs, drivers and servers
            # workers started together on a fresh database race to create its tables: the
            # loser finds them made on the next try
            if "UniqueViolation" in str(exc) or "already exists" in str(exc):
                if attempt < 3:
                    time.sleep(0.5 + attempt)
                    continue
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ConfigError(f"--storage {storage!r}: cannot open the study ({first})") from None
    raise AssertionError("unreachable")


def tune(job: TuneJob, jobs: int, out: Path) -> dict[str, Any]:
    """Run ``jobs`` worker processes of ``job.trials`` trials each on one shared study, then
    write the best configuration, the trials and a plot into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    open_study(job.storage, job.study, job.objective)
    # detect once, here, before the workers read the cache
    for p in job.paths:
        prepare_log(p, job.config, job.cache_dir)
    if jobs == 1:
        _worker(job, 0)
    else:
        ctx = multiprocessing.get_context("spawn")
        procs = [ctx.Process(target=_worker, args=(job, w)) for w in range(jobs)]
        for proc in procs:
            proc.start()
        for proc in procs:
            proc.join()
        failed = [p.exitcode for p in procs if p.exitcode]
        if failed:
            raise ConfigError(f"{len(failed)} tuning worker(s) failed (exit {failed[0]})")
    study = open_study(job.storage, job.study, job.objective)
    return _write_results(study, job, out)


def _write_results(study, job: TuneJob, out: Path) -> dict[str, Any]:
    import optuna

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        raise ConfigError(f"study {job.study!r} has no completed trial")
    best = study.best_trial
    config = dataclasses.replace(job.config, filter=SearchSpace.apply(best.params, job.config.filter))
    with atomic_text(out / "best.toml") as fh:
        fh.write(f"# runway-nav tune: study {job.study!r}, objective {job.objective}, best of "
                 f"{len(done)} trials (trial {best.number}: {best.value:.6g})\n")
        fh.write(dump_toml(config))
    with atomic_text(out / "trials.csv") as fh:
        w = csv.writer(fh)
        names = sorted(best.params)
        w.writerow(["trial", "value", *names])
        for t in done:
            w.writerow([t.number, f"{t.value:.6g}", *(f"{t.params[n]:.6g}" for n in names)])
    _plot(done, job, out / "search.png")
    return {"trials": len(done), "best_value": best.value, "best_params": best.params,
            "best_trial": best.number}


def _plot(trials, job: TuneJob, path: Path) -> None:
    from tools.plots import _pyplot

    plt = _pyplot()
    values = np.array([t.value for t in sorted(trials, key=lambda t: t.number)])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    ax.plot(values, "C0.", label="trial")
    ax.plot(np.minimum.accumulate(values), "C1-", label="best so far")
    ax.set_xlabel("trial")
    ax.set_ylabel(job.objective)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"study {job.study}")
    ns = np.array([t.params["noise_scale"] for t in trials])
    ls = np.array([t.params["line_noise_scale"] for t in trials])
    v = np.array([t.value for t in trials])
    sc = bx.scatter(ns, ls, c=np.minimum(v, np.percentile(v, 90)), cmap="viridis_r", s=18)
    bx.set_xscale("log")
    bx.set_yscale("log")
    bx.set_xlabel("IMU noise scale")
    bx.set_ylabel("line noise scale")
    fig.colorbar(sc, ax=bx, label=job.objective)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
