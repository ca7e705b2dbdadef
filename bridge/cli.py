"""`p2dbm` command line: one subcommand per module, imported only when used.

Each command module defines `add_arguments(parser)` and `main(args) -> int`. Errors a user
can act on are raised as `UserError` and printed as one line with exit code 2."""
from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help). Add a command by adding a line here.
COMMANDS: dict[str, tuple[str, str]] = {
    "scenarios": ("bridge.commands.scenarios", "list the merge scenarios"),
    "run": ("bridge.commands.run", "run one episode (in-process or over Zenoh)"),
    "eval": ("bridge.commands.evaluate", "run a planners x scenarios x seeds grid in parallel"),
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="p2dbm", description=__doc__.splitlines()[0])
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
    cmd_parser = argparse.ArgumentParser(prog=f"p2dbm {name}", description=COMMANDS[name][1])
    module.add_arguments(cmd_parser)
    args = cmd_parser.parse_args(argv[1:])
    try:
        return int(module.main(args) or 0)
    except UserError as e:
        print(f"p2dbm {name}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"p2dbm {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    from bridge.cli import main as _main  # one UserError class, not a second copy in __main__

    sys.exit(_main())
