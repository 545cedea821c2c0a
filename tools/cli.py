"""The ``runway-nav`` command.

* ``process``: logs in, trajectories, plots and reports out (:mod:`tools.process`);
* ``simulate``: an approach written as an MCAP log, with rendered images;
* ``demo``: the main job on the built-in default scenario;
* ``inspect``: a log's topics and the health of its streams.
"""

from __future__ import annotations

import argparse
import os
import sys
from concurrent.futures.process import BrokenProcessPool
from importlib.metadata import PackageNotFoundError, version

from data.errors import LogError
from fusion.errors import FusionError
from tools.configfile import ConfigError
from vision.errors import VisionError


def package_version() -> str:
    """The installed runway-nav's version (``0+unknown`` from a source tree not installed)."""
    try:
        return version("runway-nav")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="runway-nav",
        description="Inertial/vision navigation for aircraft landing from the runway's lines.",
    )
    parser.add_argument("--version", action="version", version=f"runway-nav {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    demo = sub.add_parser("demo", help="run the main job on the built-in default scenario")
    demo.add_argument("--scenario", metavar="TOML", help="scenario file (default: built-in)")
    demo.add_argument("--seed", type=int, help="override the scenario's seed")
    demo.add_argument("--out", metavar="DIR",
                      help="keep the log and the results here (default: a temporary folder)")
    demo.add_argument("--jobs", "-j", type=int, default=min(2, os.cpu_count() or 1), metavar="N",
                      help="worker processes for the log's detection, as process --jobs "
                           "(default: 2, or 1 on a one-core machine; the results are the same)")
    simulate = sub.add_parser("simulate", help="simulate an approach and write it as an MCAP log")
    simulate.add_argument("--scenario", metavar="TOML", help="scenario file (default: built-in)")
    simulate.add_argument("--seed", type=int, help="override the scenario's seed")
    simulate.add_argument("--out", "-o", required=True, metavar="FILE.mcap")
    simulate.add_argument("--images", choices=["jpeg", "raw", "none"], default="jpeg",
                          help="camera images: JPEG CompressedImage (default), raw mono8, none")
    simulate.add_argument("--tum", metavar="FILE", help="also write the truth as a TUM trajectory")
    simulate.add_argument("--duration", type=float, metavar="S",
                          help="simulate only the first S seconds of the approach")
    simulate.add_argument("--start-distance", type=float, metavar="M",
                          help="start this far before the threshold (default: the scenario's)")
    simulate.add_argument("--imu-grade", metavar="GRADE",
                          help="IMU error preset (navigation, tactical, industrial, consumer)")
    simulate.add_argument("--render", metavar="PRESET",
                          help="rendering preset: clear, haze, low-sun, plain, none")
    simulate.add_argument("--no-lines", action="store_true",
                          help="leave out the simulated detector's /runway/lines (a log as a "
                               "real camera records it: images only)")
    process = sub.add_parser(
        "process", help="process logs: detection, filter, smoother; trajectory, plots, report",
        description="Process MCAP logs end to end. Per log, OUT gets result.mcap, "
                    "trajectory.tum (smoothed), trajectory_filter.tum, estimates.csv, summary.json "
                    "and PNG plots; with several logs, one folder each and a combined summary.csv.")
    process.add_argument("logs", nargs="*", metavar="LOG.mcap",
                         help="MCAP files, or ROS 2 bag folders holding one")
    process.add_argument("--out", "-o", metavar="DIR", help="output folder (required with logs)")
    process.add_argument("--config", "-c", metavar="TOML",
                         help="configuration file (see --print-config for every key)")
    process.add_argument("--print-config", action="store_true",
                         help="print the default configuration as a file --config accepts, exit")
    process.add_argument("--topic", action="append", default=[], metavar="KIND=TOPIC",
                         help="the topic of a kind: imu, image, camera_info, runway_lines, truth "
                              "(default: found by message type); repeatable")
    process.add_argument("--runway-length", type=float, metavar="M",
                         help="runway length, m (or [runway] in the config)")
    process.add_argument("--runway-width", type=float, metavar="M", help="runway width, m")
    process.add_argument("--lines", choices=["auto", "log", "detect"],
                         help="where the runway lines come from: the log's RunwayLines topic, "
                              "detection in its images, or auto (the log's when it has them)")
    process.add_argument("--mode", choices=["line-position", "lines", "ins-attitude"],
                         help="filter measurement model (default: line-position, the paper's)")
    process.add_argument("--jobs", "-j", type=int, default=1, metavar="N",
                         help="worker processes: logs in parallel, or one log's detection "
                              "(the frames searched from the running filter are decoded and "
                              "tracked in the workers while the filter runs in order; before "
                              "it starts, acquisitions run ahead in them)")
    process.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    tune = sub.add_parser(
        "tune", help="tune the filter's noise parameters over logs (Optuna)",
        description="Search the filter's noise parameters over one or many logs with Optuna. "
                    "Lines are detected once per log and cached; each trial reruns the filter. "
                    "Writes best.toml (a config process accepts), trials.csv and search.png.")
    tune.add_argument("logs", nargs="+", metavar="LOG.mcap")
    tune.add_argument("--storage", default="sqlite:///runway-nav-tune.db", metavar="URL",
                      help="Optuna storage: a local SQLite file (default, resumable) or "
                           "postgresql://user@host/db to share one study between machines")
    tune.add_argument("--study", default="runway-nav", metavar="NAME",
                      help="study name (the same name on every machine joins one study)")
    tune.add_argument("--trials", type=int, default=40, metavar="N", help="trials per worker")
    tune.add_argument("--jobs", "-j", type=int, default=1, metavar="N",
                      help="worker processes on this machine")
    tune.add_argument("--objective", choices=["nll", "rmse", "nees"], default="nll",
                      help="innovation negative log-likelihood (no truth needed), position "
                           "RMSE or NEES consistency against the logs' ground truth")
    tune.add_argument("--out", "-o", default="tune", metavar="DIR",
                      help="output folder (default: ./tune)")
    tune.add_argument("--config", "-c", metavar="TOML", help="base configuration")
    tune.add_argument("--runway-length", type=float, metavar="M")
    tune.add_argument("--runway-width", type=float, metavar="M")
    tune.add_argument("--seed", type=int, default=0, help="sampler seed")
    inspect = sub.add_parser("inspect", help="list a log's topics and check its streams")
    inspect.add_argument("log", metavar="FILE.mcap")
    inspect.add_argument("--topic", action="append", default=[], metavar="KIND=TOPIC",
                         help="choose the topic of a kind (imu, image, camera_info, pose, "
                              "runway_lines, transform); repeatable")
    return parser


def _inspect(args: argparse.Namespace) -> int:
    import warnings

    from data.mcap_reader import LogReader, LogWarning

    topics = {}
    for item in args.topic:
        kind, sep, topic = item.partition("=")
        if not sep or not topic:
            raise LogError(f"--topic takes KIND=TOPIC, got {item!r}")
        topics[kind] = topic
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)  # collected in the report, printed below
        reader = LogReader(args.log, topics=topics, required=())
        print(f"{args.log}: {len(reader.summary.topics)} topics"
              f"{'' if reader.summary.has_summary else ' (no valid summary: counts from a scan)'}")
        print(reader.summary.table())
        print("reading " + ", ".join(f"{k}: {v}" for k, v in reader.selection.items()))
        for kind in ("imu", "image", "camera_info", "pose", "runway_lines"):
            candidates = [t.topic for t in reader.summary.of_kind(kind)]
            if kind not in reader.selection and len(candidates) > 1:
                print(f"not reading {kind}: {len(candidates)} candidates ({', '.join(candidates)});"
                      f" choose with --topic {kind}=TOPIC")
        for _ in reader:
            pass
    report = reader.report
    for stats in report.streams.values():
        print("  " + stats.describe())
    for topic, why in report.skipped_channels.items():
        print(f"  skipped {topic}: {why}")
    for message in report.warnings:
        print(f"warning: {message}", file=sys.stderr)
    print("complete" if report.complete else "INCOMPLETE: the read stopped before the end")
    return 0 if report.complete else 1


def _process(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from tools.process import load_config, print_config, process_many

    if args.print_config:
        print(print_config(), end="")
        return 0
    if not args.logs:
        raise ConfigError("give one or more logs (LOG.mcap ...) and --out DIR")
    if not args.out:
        raise ConfigError("--out DIR is required")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
    config = load_config(args.config)
    topics = dataclasses.asdict(config.topics)
    for item in args.topic:
        kind, sep, topic = item.partition("=")
        if not sep or not topic or kind not in topics:
            raise ConfigError(f"--topic takes KIND=TOPIC with KIND one of {', '.join(topics)}, "
                              f"got {item!r}")
        topics[kind] = topic
    runway = config.runway
    if args.runway_length is not None or args.runway_width is not None:
        runway = dataclasses.replace(runway, length_m=args.runway_length or runway.length_m,
                                     width_m=args.runway_width or runway.width_m, corners_m=())
    runway.validate()
    changes = {"topics": dataclasses.replace(config.topics, **topics), "runway": runway}
    if args.lines:
        changes["lines"] = args.lines
    if args.mode:
        changes["filter"] = config.filter.replace(mode=args.mode)
    config = dataclasses.replace(config, **changes)
    for path in args.logs:
        if not Path(path).exists():
            raise ConfigError(f"{path}: no such file")
    summaries, failures = process_many(args.logs, config, Path(args.out), args.jobs, args.quiet)
    for s in summaries:
        truth = s.get("truth", {}).get("smoother") or s.get("truth", {}).get("filter")
        tail = ""
        if truth:
            r = truth["rmse_position_last_30s_m (cross, along, height)"]
            tail = f"; RMSE last 30 s {r[0]:.2f} / {r[1]:.2f} / {r[2]:.2f} m"
        print(f"{s['log']}: {s['frames_with_lines']}/{s['frames']} frames with lines, "
              f"{s['timings_s']['total_s']:.1f} s{tail}")
        for w in s["warnings"]:
            print(f"  warning: {w}", file=sys.stderr)
    for f in failures:
        print(f"runway-nav: error: {f}", file=sys.stderr)
    print(f"results in {args.out}")
    return 1 if failures else 0


def _tune(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from tools.process import load_config
    from tools.tune import TuneJob, tune

    if args.trials < 1 or args.jobs < 1:
        raise ConfigError("--trials and --jobs must be at least 1")
    config = load_config(args.config)
    if args.runway_length is not None or args.runway_width is not None:
        config = dataclasses.replace(config, runway=dataclasses.replace(
            config.runway, length_m=args.runway_length or config.runway.length_m,
            width_m=args.runway_width or config.runway.width_m, corners_m=()))
    config.runway.validate()
    for path in args.logs:
        if not Path(path).exists():
            raise ConfigError(f"{path}: no such file")
    out = Path(args.out)
    job = TuneJob(tuple(args.logs), config, args.storage, args.study, args.objective,
                  args.trials, out / "cache", seed=args.seed)
    result = tune(job, args.jobs, out)
    print(f"study {args.study!r}: {result['trials']} trials, best {args.objective} "
          f"{result['best_value']:.6g} (trial {result['best_trial']}): "
          + ", ".join(f"{k} {v:.4g}" for k, v in sorted(result["best_params"].items())))
    print(f"best configuration in {out / 'best.toml'}")
    return 0


def _simulate_scenario(args: argparse.Namespace):
    from tools.sim.scenario import RENDER_PRESETS

    scenario = _scenario(args)
    if args.duration is not None:
        if not args.duration > 0:
            raise ConfigError(f"--duration must be positive, got {args.duration}")
        scenario = scenario.replace(approach={"duration_s": args.duration})
    if args.start_distance is not None:
        scenario = scenario.replace(approach={"start_distance_m": args.start_distance})
    if args.imu_grade is not None:
        scenario = scenario.replace(imu={"grade": args.imu_grade})
    if args.render is not None:
        if args.render not in RENDER_PRESETS:
            raise ConfigError(f"--render: unknown preset {args.render!r}; presets: "
                              f"{', '.join(RENDER_PRESETS)}")
        scenario = scenario.replace(render=RENDER_PRESETS[args.render])
    return scenario


def _scenario(args: argparse.Namespace):
    from tools.sim.scenario import Scenario, load_scenario

    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    return scenario.replace(seed=args.seed) if args.seed is not None else scenario


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        if args.command == "demo":
            from tools.demo import run

            if args.jobs < 1:
                raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
            print(run(_scenario(args), args.out, args.jobs))
            return 0
        if args.command == "inspect":
            return _inspect(args)
        if args.command == "process":
            return _process(args)
        if args.command == "tune":
            return _tune(args)
        if args.command == "simulate":
            from data.export import write_tum
            from tools.sim.log import DEFAULT_EPOCH, write_simulation
            from tools.sim.simulator import simulate

            sim = simulate(_simulate_scenario(args))
            write_simulation(sim, args.out, images=args.images, simulated_lines=not args.no_lines)
            if args.tum:
                write_tum(args.tum, sim.truth.t + DEFAULT_EPOCH, sim.truth.position_w,
                          sim.truth.quaternion)
            print(f"wrote {args.out}: {len(sim.imu)} IMU samples, {len(sim.frames)} camera frames "
                  f"({args.images} images), {sim.truth.t[-1]:.1f} s")
            return 0
    except (VisionError, FusionError, ConfigError, LogError) as exc:
        # one line; details such as a log's topic table are for `runway-nav inspect`
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        hint = " (runway-nav inspect LOG lists them)" if first.endswith("topics in the file:") else ""
        print(f"runway-nav: error: {first.removesuffix('; topics in the file:')}{hint}",
              file=sys.stderr)
        return 2
    except BrokenProcessPool:  # a worker killed (out of memory, a signal): nothing written for it
        print("runway-nav: error: a worker process ended abruptly (out of memory, or killed); "
              "no output of the logs it held was written: run again, with fewer --jobs",
              file=sys.stderr)
        return 2
    except OSError as exc:  # unreadable input, unwritable output, full disk
        name = f" {exc.filename}" if exc.filename else ""
        print(f"runway-nav: error:{name}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
