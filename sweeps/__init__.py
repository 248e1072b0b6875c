"""Experiment and benchmark scripts (run as `python -m sweeps.NAME`)."""
