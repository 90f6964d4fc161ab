"""The ``freecap`` console command: a thin layer of argument parsing over the stages.

Each subcommand lives in its own module under ``freecap_graph/cli/`` and exposes
``register(subparsers)``; its handler returns an exit code. User mistakes
(``InputError``, missing files) print one line to stderr and exit with code 2: never a
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from freecap_graph.io.errors import InputError

# Subcommand modules, in the order they appear in --help. Modules that are not present
# (a stage that has not landed) are skipped.
_COMMANDS = ("validate", "simulate", "run", "batch", "eval", "export", "view", "detect2d",
             "bench", "demo")

EXIT_USAGE = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="freecap",
        description="Calibration-free multi-person motion capture from one LiDAR and moving "
                    "cameras.")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in _COMMANDS:
        try:
            mod = importlib.import_module(f"freecap_graph.cli.cmd_{name}")
        except ModuleNotFoundError as e:
            if e.name == f"freecap_graph.cli.cmd_{name}":
                continue
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING if args.quiet else (logging.DEBUG if args.verbose else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"freecap {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except FileNotFoundError as e:
        print(f"freecap {args.command}: error: {e.filename}: file not found", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"freecap {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
