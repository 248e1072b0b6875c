"""mjx-standup: learn, verify and repair a humanoid stand-up routine in MuJoCo MJX."""

__version__ = "0.1.0"
