"""What a monitoring run is asked to do: its settings, scenarios, repair schedules.

`MonitorConfig` splits into the sizes that fix the compiled program's shapes
(`iterations`, `episodes`, `max_steps`: `MonitorShape`) and the values a sweep may
vary without recompiling (`MonitorParams`: τ, λ, ε, noise, K, precision, early
stopping). A `Scenario` is a fault, a repair schedule, a seed and a number of
episodes per iteration; a `Schedule` is a repair mode and its δ values.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import re

from mjx_standup.learn.counts import RESCALE_K
from mjx_standup.verify.repair import PAPER_DELTAS, TOTAL_DELTA


class MonitorError(ValueError):
    """A monitoring run that cannot be done as asked (one line for the CLI)."""


class Mode(enum.StrEnum):
    """How repair moves probability: `delta` (the paper's δ schedule), `total`
    (the reference monitor's: all of a state's mass at once, one tiny δ)."""

    DELTA = "delta"
    TOTAL = "total"


class Stop(enum.IntEnum):
    """Why a scenario stopped (stored as its integer in checkpoints)."""

    RUNNING = 0
    BOUND = 1  # the policy it ran met λ on its own evidence (total ≤ λ)
    CONVERGED = 2  # repair gained less than ε (from the second iteration on)
    ITERATIONS = 3  # the last iteration ran

    @property
    def label(self) -> str:
        return self.name.lower()


STOP_REASONS = tuple(s.label for s in Stop)


@dataclasses.dataclass(frozen=True)
class MonitorShape:
    """The sizes that fix the shapes of the batched program."""

    iterations: int = 10
    episodes: int = 50  # per iteration and scenario (a scenario may override)
    max_steps: int = 30


@dataclasses.dataclass(frozen=True)
class MonitorParams:
    """Values a sweep may vary from scenario to scenario (data, not shapes)."""

    tau: float = 10.0  # softmax temperature of σ from Q
    bound: float = 1e-3  # λ
    improve_eps: float = 1e-6  # ε
    joint_noise_deg: float = 2.0  # initial joint noise of every episode
    rescale_k: float = RESCALE_K
    # When (s, a) totals above K are rescaled to K: "load" (the reference: once,
    # the learned counts as the monitor loads them) or "iteration" (after every
    # iteration, the new evidence included).
    rescale: str = "load"
    precision: float = 1e-6  # certified error of every check
    early_stop: bool = True
    # Repair moves mass from actions as good as a_safe too (the paper's rule);
    # False: only from strictly worse ones.
    repair_ties: bool = True


@dataclasses.dataclass(frozen=True)
class MonitorConfig(MonitorShape, MonitorParams):
    """Every monitoring setting (flat, as config.json stores it)."""

    @property
    def shape(self) -> MonitorShape:
        return MonitorShape(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(MonitorShape)}
        )

    @property
    def params(self) -> MonitorParams:
        return MonitorParams(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(MonitorParams)}
        )

    def validate(self) -> None:
        for name in ("iterations", "episodes", "max_steps"):
            if getattr(self, name) < 1:
                raise MonitorError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        if not 0 <= self.bound <= 1:
            raise MonitorError(f"the bound λ must be in [0, 1], got {self.bound}")
        if not 0 < self.improve_eps < 1 or not 0 < self.precision < 1:
            raise MonitorError("ε and the precision must be in (0, 1)")
        for name in ("tau", "joint_noise_deg", "rescale_k"):
            if not math.isfinite(getattr(self, name)):
                raise MonitorError(
                    f"{name} must be a finite number, got {getattr(self, name)}"
                )
        if self.tau < 0 or self.joint_noise_deg < 0 or self.rescale_k <= 0:
            raise MonitorError("need τ ≥ 0, joint noise ≥ 0 and K > 0")
        if self.rescale not in ("load", "iteration"):
            raise MonitorError(
                f"rescale must be 'load' or 'iteration', got {self.rescale!r}"
            )


@dataclasses.dataclass(frozen=True)
class Schedule:
    """A repair schedule: the mode and its δ values, largest first."""

    mode: Mode
    deltas: tuple[float, ...]


def parse_schedule(text: str) -> Schedule:
    """`total` (δ = 1e-6), `total:<δ>`, `paper` (0.2, 0.1, 0.05, 0.01), or a δ
    list such as `0.2,0.1,0.05,0.01`."""
    t = text.strip()
    if t in ("total", ""):
        return Schedule(Mode.TOTAL, (TOTAL_DELTA,))
    if t == "paper":
        return Schedule(Mode.DELTA, PAPER_DELTAS)
    mode, values = (Mode.TOTAL, t[6:]) if t.startswith("total:") else (Mode.DELTA, t)
    try:
        deltas = tuple(float(v) for v in values.split(",") if v.strip())
    except ValueError:
        deltas = ()
    if not deltas or any(not 0 < d < 1 for d in deltas):
        raise MonitorError(
            f"bad repair schedule {text!r}: use 'total', 'total:<δ>', 'paper' or "
            "δ values in (0, 1) such as 0.2,0.1,0.05,0.01"
        )
    if mode is Mode.TOTAL and len(deltas) != 1:
        raise MonitorError(f"bad repair schedule {text!r}: 'total' takes one δ")
    return Schedule(mode, deltas)


@dataclasses.dataclass(frozen=True)
class Scenario:
    fault: str  # a catalogue name or fault grammar
    schedule: str = "total"
    seed: int = 0
    episodes: int | None = None  # None: MonitorConfig.episodes
    iterations: int | None = None  # None: MonitorConfig.iterations
    # Values of MonitorParams this scenario runs with instead of the config's
    # (e.g. {"bound": 0.01, "joint_noise_deg": 0.0}): a sweep over them is one
    # batch, since none of them changes a shape.
    params: tuple[tuple[str, object], ...] = ()

    @property
    def slug(self) -> str:
        f = re.sub(r"[^A-Za-z0-9._-]+", "-", self.fault).strip("-")
        s = re.sub(r"[^A-Za-z0-9._-]+", "-", self.schedule).strip("-")
        e = "" if self.episodes is None else f"__ep{self.episodes}"
        i = "" if self.iterations is None else f"__it{self.iterations}"
        p = "".join(
            "__" + re.sub(r"[^A-Za-z0-9._-]+", "-", f"{k}{v}") for k, v in self.params
        )
        return f"{f}__{s}__seed{self.seed}{e}{i}{p}"

    def config(self, cfg: MonitorConfig) -> MonitorConfig:
        """`cfg` with this scenario's parameter values (validated)."""
        fields = {f.name for f in dataclasses.fields(MonitorParams)}
        unknown = [k for k, _ in self.params if k not in fields]
        if unknown:
            raise MonitorError(
                f"{', '.join(unknown)}: not a value a scenario may vary "
                f"({', '.join(sorted(fields))})"
            )
        out = dataclasses.replace(cfg, **dict(self.params))
        out.validate()
        return out


def scenarios(faults, schedules, seeds: int, episodes=(None,)) -> list[Scenario]:
    """Every fault × schedule × seed (0..seeds-1) × episodes-per-iteration (None:
    the config's)."""
    return [
        Scenario(f, s, seed, e)
        for f in faults
        for s in schedules
        for seed in range(seeds)
        for e in episodes
    ]
