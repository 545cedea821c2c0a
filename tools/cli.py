"""The ``runway-nav`` command.

Subcommands arrive with the issues that build them (``simulate``, ``process``, ``tune``); today:
``demo`` and the benchmarks.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import PackageNotFoundError, version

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
    demo.add_argument("--frames", type=int, default=12, help="camera frames along the approach")
    demo.add_argument("--sigma-px", type=float, default=0.5, help="edge-point noise, pixels")
    demo.add_argument("--seed", type=int, default=0)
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

            if args.frames < 1:
                parser.error("--frames must be at least 1")
            if not args.sigma_px > 0:
                parser.error("--sigma-px must be positive")
            print(run(args.frames, args.sigma_px, args.seed))
            return 0
    except VisionError as exc:
        print(f"runway-nav: error: {exc}", file=sys.stderr)
        return 2
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
