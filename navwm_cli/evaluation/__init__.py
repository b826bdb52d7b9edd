"""Benchmarks of the world model (generation) and of the planner (closed-loop navigation)."""
