"""Shared pieces of the command line: the one-line error, the parser, argument types.

Every argument type refuses what it cannot use with a message naming the value
(argparse prints it on one line, exit status 2): numbers must be finite and in
range, sizes must fit in memory before anything is allocated.
"""

from __future__ import annotations

import argparse
import math

# Preset names spelled out (mjx_standup.presets.NAMES): building the parser must
# not import the simulator (MuJoCo picks its GL platform when first imported, and
# `scripted --render` sets it only once it knows it renders). A test checks.
PRESET_NAMES = ("demo", "paper", "tiny")

# The largest batch, episode count or size an option accepts: far above any real
# run, far below what would overflow the int32 arrays or the host's memory.
MAX_SIZE = 10_000_000
MAX_EPISODES = 100_000_000


class UserError(Exception):
    """A problem with what the user asked for; printed as one line."""


class Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block): exit status 2."""

    def error(self, message):
        self.exit(2, f"mjx-standup: error: {message} (see {self.prog} --help)\n")


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def finite(text: str) -> float:
    """Any finite number."""
    return _float(text)


def nonnegative(text: str) -> float:
    """A finite number ≥ 0."""
    value = _float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be ≥ 0, got {text}")
    return value


def positive(text: str) -> float:
    """A finite number > 0."""
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def timestep(text: str) -> float:
    """A physics step in seconds that divides the 50 ms control period."""
    from mjx_standup.sim.constants import check_timestep

    try:
        return check_timestep(positive(text))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{e} (e.g. 0.002, 0.0025, 0.005)") from None


def contacts(text: str) -> int:
    """MJX's contact slots: a whole number >= 0 (0: every slot)."""
    from mjx_standup.sim.constants import check_contacts

    try:
        return check_contacts(_int(text))
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def fault(text: str) -> str:
    """A fault specification that sim.faults parses (not one resolved on a
    learned policy, such as action:top1)."""
    from mjx_standup.sim.faults import FaultError, parse_fault

    try:
        parse_fault(text)
    except FaultError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text.strip()


def share(text: str) -> float:
    """A fraction in the closed interval [0, 1]."""
    value = _float(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def probability(text: str) -> float:
    """A number in the open interval (0, 1)."""
    value = _float(text)
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1), got {text}")
    return value


def unit(text: str) -> float:
    """A number in [0, 1]."""
    value = _float(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None


def whole(text: str) -> int:
    """Any whole number (the library checks its range)."""
    return _int(text)


def count(limit: int = MAX_SIZE):
    """A whole number in 1..limit."""

    def parse(text: str) -> int:
        value = _int(text)
        if not 1 <= value <= limit:
            raise argparse.ArgumentTypeError(f"must be in 1..{limit:,}, got {text}")
        return value

    parse.__name__ = "count"
    return parse


def seed(text: str) -> int:
    """A PRNG seed in 0..2³² − 1."""
    value = _int(text)
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"seeds are 0..4294967295, got {text}")
    return value


def deltas(text: str) -> tuple[float, ...]:
    """A comma-separated δ schedule, each in (0, 1)."""
    try:
        values = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not values or any(not 0 < v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"each δ must be in (0, 1): {text!r}")
    return values


def action_list(text: str) -> tuple[int, ...]:
    """Comma-separated increment action ids 0..728 (at least one)."""
    try:
        ids = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a list of action ids: {text!r} (e.g. 475,579,12)"
        ) from None
    if not ids or min(ids) < 0 or max(ids) > 728:
        raise argparse.ArgumentTypeError(f"action ids must be in 0..728: {text!r}")
    return ids
