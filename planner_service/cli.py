"""Transition only (removed once every import names the new modules): the `p2dbm` dispatcher
is `p2dbm_cli`; UserError is in planner_service.errors, the argument types in
planner_service.arguments."""
from planner_service.arguments import float_in, int_at_least
from planner_service.errors import UserError

__all__ = ["UserError", "float_in", "int_at_least"]
