"""`p2dbm` subcommands that run on the planner side (no SUMO)."""
