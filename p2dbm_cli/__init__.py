"""`p2dbm` command line: one subcommand per module, imported only when used.

The dispatcher sits above both sides: it names the command modules of the bridge
(`bridge.commands`) and of the planner side (`planner_service.commands`); neither side
imports it. Each command module defines `add_arguments(parser)` and `main(args) -> int`.
Errors a user can act on are raised as `planner_service.errors.UserError` (or rejected by
argparse) and printed as one line on stderr with exit code 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from planner_service.errors import UserError

# name -> (module, one-line help). Add a command by adding a line here. The module is
# imported only when its command runs (start-up: `p2dbm --help` loads no numpy, SUMO or Zenoh).
COMMANDS: dict[str, tuple[str, str]] = {
    "scenarios": ("bridge.commands.scenarios", "list the merge scenarios"),
    "scenario": ("bridge.commands.scenario", "scenario new NAME --net --from --to: a scenario folder from any SUMO network"),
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
    "train-plant": ("planner_service.commands.train_plant", "train the PlanT baseline (object-level transformer, imitation)"),
    "forecast-eval": ("planner_service.commands.forecast_eval", "minADE/minFDE of a checkpoint vs constant velocity"),
}
TRANSPORT = "planner_service.transport"
"""The only module that opens Zenoh sessions: imported by a command that uses the network."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a bad argument is one stderr line (no usage block) and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def main(argv: list[str] | None = None) -> int:
    code = _dispatch(argv)
    transport = sys.modules.get(TRANSPORT)  # not imported: no session was opened
    if transport is not None and transport.unclosed_sessions():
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
