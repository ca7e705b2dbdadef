"""`p2dbm` command line: one subcommand per module, imported only when used.

Each command module defines `add_arguments(parser)` and `main(args) -> int`. Errors a user
can act on are raised as `UserError` (or rejected by argparse) and printed as one line on
stderr with exit code 2, never a traceback. This module sits in `planner_service` so both
sides import it (the bridge imports the planner side, never the other way round); the
command table names bridge commands only as module strings, imported when called.
"""
from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
from typing import Callable

# name -> (module, one-line help). Add a command by adding a line here.
COMMANDS: dict[str, tuple[str, str]] = {
    "scenarios": ("bridge.commands.scenarios", "list the merge scenarios"),
    "run": ("bridge.commands.run", "run one episode (in-process or over Zenoh)"),
    "eval": ("bridge.commands.evaluate", "run a planners x scenarios x seeds grid in parallel"),
    "summarize": ("bridge.commands.summarize", "the benchmark table (Table I form) and chart from results.csv files"),
    "collect": ("bridge.commands.collect", "collect training scenes from a driver (default data_policy)"),
    "serve": ("planner_service.commands.serve", "host a registered planner over Zenoh"),
    "planners": ("bridge.commands.planners", "list the planners alive on the Zenoh network, with their info"),
    "watch": ("bridge.commands.watch", "print a live one-line status per running episode"),
    "replay": ("bridge.commands.replay", "re-run a planner on the scenes of an MCAP recording and diff its targets"),
    "bench": ("bridge.commands.bench", "benchmarks (transport: encode, decode, round trip over loopback)"),
    "dataset": ("planner_service.commands.dataset", "featurize a collection into the memory-mapped sample store"),
    "train": ("planner_service.commands.train", "train a forecasting checkpoint (cpu or paper preset)"),
    "forecast-eval": ("planner_service.commands.forecast_eval", "minADE/minFDE of a checkpoint vs constant velocity"),
}


class UserError(Exception):
    """A mistake the user can fix: printed as one line, exit code 2, no traceback."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a bad argument is one stderr line (no usage block) and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# ---- argument types: checked by argparse, before anything starts ---------------------------
def int_at_least(lo: int) -> Callable[[str], int]:
    def parse(raw: str) -> int:
        try:
            v = int(raw)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{raw!r} is not an integer") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{v} must be >= {lo}")
        return v

    parse.__name__ = "integer"
    return parse


def float_in(lo: float, hi: float = math.inf, lo_open: bool = True) -> Callable[[str], float]:
    """A finite float in (lo, hi] (lo_open) or [lo, hi]."""

    def parse(raw: str) -> float:
        try:
            v = float(raw)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{raw!r} is not a number") from None
        if not math.isfinite(v) or (v <= lo if lo_open else v < lo) or v > hi:
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"{raw} must be in {left}{lo:g}, {hi:g}]")
        return v

    parse.__name__ = "number"
    return parse


def main(argv: list[str] | None = None) -> int:
    code = _dispatch(argv)
    from planner_service import transport  # noqa: PLC0415 (no zenoh import unless a session was opened)

    if transport.unclosed_sessions():
        # a session whose close timed out (a hung peer) keeps zenoh threads that would block
        # interpreter exit: the result is written, so leave now
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _dispatch(argv: list[str] | None) -> int:
    parser = OneLineParser(prog="p2dbm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0
    name = argv[0]
    if name not in COMMANDS:
        print(f"p2dbm: unknown command {name!r}; valid: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    cmd_parser = OneLineParser(prog=f"p2dbm {name}", description=COMMANDS[name][1])
    module.add_arguments(cmd_parser)
    try:
        args = cmd_parser.parse_args(argv[1:])
    except SystemExit as e:  # --help (0) or a bad argument (2, already printed)
        return int(e.code or 0)
    try:
        return int(module.main(args) or 0)
    except UserError as e:
        print(f"p2dbm {name}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"p2dbm {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    from planner_service.cli import main as _main  # one UserError class, not a second copy in __main__

    sys.exit(_main())
