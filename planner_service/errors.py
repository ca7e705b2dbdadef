"""The error both sides raise for a mistake the user can fix (a bad scenario name, a missing
checkpoint, an unreachable planner): the `p2dbm` dispatcher prints it as one line on stderr
and exits with code 2, never a traceback."""


class UserError(Exception):
    """A mistake the user can fix: printed as one line, exit code 2, no traceback."""
