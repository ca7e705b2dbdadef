"""Planner side: the wire contract, planners, the model, training and the Zenoh service.

Never imports SUMO. Importing this package does nothing (no torch, no Zenoh session)."""
