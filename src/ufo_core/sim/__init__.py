"""Simulation: the training model built from a RobotSpec, and backends that step many worlds."""
