"""Trajectory datasets: the GNM-compatible on-disk format, checks, windows, collection."""
