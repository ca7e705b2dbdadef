"""SUMO side: simulation, ego kinematics, PID stage, scene building, outcome rules, episodes.

Never imports torch. Importing this package does nothing (libsumo is imported lazily)."""
