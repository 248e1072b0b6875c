"""Experiment scripts over faults, δ schedules, seeds and episodes
(`python -m sweeps.NAME`): short, copyable uses of the library that print and
write their tables."""
