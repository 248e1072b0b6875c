"""Benchmarks and stand-up design/validation scripts (`python -m benchmarks.NAME`);
BENCHMARKS.md records what they measured."""
