"""The ``runway-nav`` command.

Subcommands arrive with the issues that build them (``simulate``, ``process``, ``tune``); today:
``demo`` and the benchmarks.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import PackageNotFoundError, version

from fusion.errors import FusionError
from tools.scenario import ConfigError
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
    demo.add_argument("--every", type=float, default=4.0, metavar="S",
                      help="print a row every S seconds (default 4)")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        if args.command == "demo":
            from tools.demo import run
            from tools.scenario import Scenario, load_scenario

            if not args.every > 0:
                parser.error("--every must be positive")
            scenario = load_scenario(args.scenario) if args.scenario else Scenario()
            if args.seed is not None:
                scenario = scenario.replace(seed=args.seed)
            print(run(scenario, args.every))
            return 0
    except (VisionError, FusionError, ConfigError) as exc:
        print(f"runway-nav: error: {exc}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
