"""`smolmem` entry point: parses subcommands, prints results, turns user errors into one-line messages."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from smolmem.cli import curate, demo, hw, info, perception, results, serve, sim, train
from smolmem.cli import eval as eval_cli
from smolmem.console import quiet_libraries
from smolmem.errors import SmolMemError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="smolmem",
        description="smolmem: SO100/SO101 twins, datasets and memory-augmented policies on top of LeRobot.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="show library log messages")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    demo.add_parser(sub)
    sim.add_parser(sub)
    train.add_parser(sub)
    eval_cli.add_parser(sub)
    results.add_parser(sub)
    perception.add_parser(sub)
    curate.add_parser(sub)
    hw.add_parser(sub)
    serve.add_parser(sub)
    info.add_parser(sub)
    return parser


def _stop(_signum, _frame) -> None:
    raise KeyboardInterrupt


def honour_stop_signals() -> None:
    """Ctrl-C, `kill -INT` and `kill` (SIGTERM) stop every command the same way: finished work is kept and the
    same command resumes. A shell that starts a command in the background ignores SIGINT for it, and Python
    then leaves it ignored, so `kill -INT` did nothing; commands that stop otherwise set their own handlers."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _stop)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and not getattr(args, "wants_extra", False):
        parser.parse_args(argv)  # the usual "unrecognized arguments" error
    args.extra = extra
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(message)s")
    if not args.verbose:
        quiet_libraries()
    from smolmem.numerics.allocator import keep_freed_memory

    keep_freed_memory()  # the in-process stages (perception training, evaluation) allocate the same way
    honour_stop_signals()
    try:
        return int(args.func(args) or 0)
    except SmolMemError as err:
        print(f"smolmem: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smolmem: interrupted; finished work is kept: re-run the same command to continue "
              "(smolmem sim record: add --resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
