"""The ``runway-nav`` command.

Subcommands arrive with the issues that build them (``process`` and ``tune`` with the filter);
today: ``demo`` (the main job on the built-in default scenario) and ``simulate`` (an approach
written as an MCAP log).
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import PackageNotFoundError, version

from data.errors import LogError
from fusion.errors import FusionError
from tools.sim.scenario import ConfigError
from vision.errors import VisionError


def _version() -> str:
    try:
        return version("runway-nav")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="runway-nav",
        description="Inertial/vision navigation for aircraft landing from the runway's lines.",
    )
    parser.add_argument("--version", action="version", version=f"runway-nav {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    demo = sub.add_parser("demo", help="run the main job on the built-in default scenario")
    demo.add_argument("--scenario", metavar="TOML", help="scenario file (default: built-in)")
    demo.add_argument("--seed", type=int, help="override the scenario's seed")
    simulate = sub.add_parser("simulate", help="simulate an approach and write it as an MCAP log")
    simulate.add_argument("--scenario", metavar="TOML", help="scenario file (default: built-in)")
    simulate.add_argument("--seed", type=int, help="override the scenario's seed")
    simulate.add_argument("--out", "-o", required=True, metavar="FILE.mcap")
    simulate.add_argument("--images", choices=["jpeg", "raw", "none"], default="jpeg",
                          help="camera images: JPEG CompressedImage (default), raw mono8, none")
    simulate.add_argument("--tum", metavar="FILE", help="also write the truth as a TUM trajectory")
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

            print(run(_scenario(args)))
            return 0
        if args.command == "inspect":
            return _inspect(args)
        if args.command == "simulate":
            from data.export import write_tum
            from tools.sim.log import DEFAULT_EPOCH, write_simulation
            from tools.sim.simulator import simulate

            sim = simulate(_scenario(args))
            write_simulation(sim, args.out, images=args.images)
            if args.tum:
                write_tum(args.tum, sim.truth.t + DEFAULT_EPOCH, sim.truth.position_w,
                          sim.truth.quaternion)
            print(f"wrote {args.out}: {len(sim.imu)} IMU samples, {len(sim.frames)} camera frames "
                  f"({args.images} images), {sim.truth.t[-1]:.1f} s")
            return 0
    except (VisionError, FusionError, ConfigError, LogError) as exc:
        print(f"runway-nav: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # unreadable input, unwritable output, full disk
        name = f" {exc.filename}" if exc.filename else ""
        print(f"runway-nav: error:{name}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
