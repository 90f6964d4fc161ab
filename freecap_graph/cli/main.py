"""The ``freecap`` console command: a thin layer of argument parsing over the stages.

Each subcommand lives in its own module under ``freecap_graph/cli/`` and exposes
``register(subparsers)``; its handler returns an exit code. User mistakes
(``InputError``, missing files) print one line to stderr and exit with code 2: never a
traceback.

A command module imports its stage inside its handler, so that ``freecap`` starts in any
environment that has the package (``--help`` must not load the graph). A command whose
module still cannot be imported because a third-party package is missing (e.g. gtsam) is
listed as unavailable and, when run, says which package is missing (exit 2).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from freecap_graph.io.errors import InputError

# Subcommand modules, in the order they appear in --help. Modules that are not present
# (a stage that has not landed) are skipped.
_COMMANDS = ("validate", "simulate", "import", "run", "batch", "eval", "export", "view", "detect2d",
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
            if not is_third_party_missing(e):
                raise
            add_unavailable(sub, name, e.name)
            continue
        mod.register(sub)
    return parser


def is_third_party_missing(error: ModuleNotFoundError) -> bool:
    """True when ``error`` is a missing (or blocked) package outside freecap_graph."""
    return bool(error.name) and error.name.split(".")[0] not in ("freecap_graph", "learned")


def add_unavailable(sub, name: str, missing_module: str) -> None:
    """Register ``name`` as a (sub)command that cannot run here: it exits with code 2 and
    names the missing package."""
    # No option prefix: every argument (even --help) lands in ``rest`` and the handler runs.
    p = sub.add_parser(name, help=f"(unavailable here: needs {missing_module})",
                       add_help=False, prefix_chars="\0")
    p.add_argument("rest", nargs="*")

    def unavailable(args) -> int:
        print(f"{p.prog}: error: needs the Python package '{missing_module}', which "
              f"cannot be imported in this environment ({sys.executable}); run it from the "
              "project's main venv (`make setup`)", file=sys.stderr)
        return EXIT_USAGE

    p.set_defaults(func=unavailable)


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
    except BrokenPipeError:
        # the reader of our output went away (`freecap validate S | head -3`): stop quietly,
        # and keep Python from failing again when it flushes stdout at exit
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141   # 128 + SIGPIPE, as a shell reports a command killed by it


if __name__ == "__main__":
    sys.exit(main())
