"""`p2dbm` command line: the dispatcher lives in `planner_service.cli` (both sides import it);
this module keeps `python -m bridge.cli ...` and `from bridge.cli import UserError` working."""
from __future__ import annotations

import sys

from planner_service.cli import COMMANDS, UserError, main

__all__ = ["COMMANDS", "UserError", "main"]

if __name__ == "__main__":
    sys.exit(main())
