"""Named presets, typed, in one place: the pipe, learning and monitoring settings and
the sweep's faults and seeds of each scale.

- `tiny`: under a minute on a 2-core CPU (CI, a quick look);
- `demo`: `mjx-standup demo`'s default, minutes on a 2-core CPU (MuJoCo C);
- `paper`: the paper's scale and protocol, for a GPU (docs/PROTOCOL.md lists every
  difference from the paper and the reference code, and the options behind them).

Every config is a frozen dataclass; `dataclasses.replace` derives variants.
"""

from __future__ import annotations

import dataclasses

from mjx_standup.learn.loop import LearnConfig
from mjx_standup.learn.pipe import PipeConfig
from mjx_standup.monitor.catalogue import PAPER_FAULTS
from mjx_standup.monitor.config import MonitorConfig, Scenario
from mjx_standup.sim.scripted import SCRIPTED

# Fault cases of the tiny preset: no fault, the learned policy's most frequent
# action colliding (the paper's choice of 579), a dead elbow. The demo runs all
# of the paper's (monitoring costs it seconds a case on a CPU).
SMALL_FAULTS = ("none", "action:top1", "actuator:left_elbow")


@dataclasses.dataclass(frozen=True)
class Preset:
    """Everything one scale of the pipeline needs."""

    name: str
    pipe: PipeConfig
    learn: LearnConfig
    monitor: MonitorConfig
    faults: tuple[str, ...]  # the sweep's fault cases
    seeds: int  # the sweep's seeds per fault
    schedules: tuple[str, ...] = ("total",)  # the sweep's repair schedules
    # Per fault case: (iterations, episodes per iteration) where they differ from
    # the monitor config's (the paper ran its cases at different sizes).
    case_sizes: tuple[tuple[str, int, int], ...] = ()

    def scenarios(self, faults=None, schedules=None, seeds=None) -> list[Scenario]:
        """The sweep's scenarios: every fault × schedule × seed, each case at its
        size (`case_sizes`) or the monitor config's."""
        sizes = {f: (i, e) for f, i, e in self.case_sizes}
        return [
            Scenario(f, s, seed, *reversed(sizes[f]) if f in sizes else (None, None))
            for f in (faults or self.faults)
            for s in (schedules or self.schedules)
            for seed in range(seeds or self.seeds)
        ]


PRESETS: dict[str, Preset] = {
    "tiny": Preset(
        name="tiny",
        # Every prefix x the scripted actions and four others (14 x 14), one
        # unperturbed repetition, so that the noise-free episodes of learning and
        # monitoring stay in the pipe.
        pipe=PipeConfig(
            actions=tuple(sorted(set(SCRIPTED) | {12, 121, 394, 700})),
            repetitions=1,
            joint_noise_deg=0.0,
            friction_jitter=0.0,
        ),
        learn=LearnConfig(
            episodes=96,
            batch=16,
            max_steps=16,
            joint_noise_deg=0.0,
            counts_capacity=1 << 16,
        ),
        monitor=MonitorConfig(
            iterations=3, episodes=8, max_steps=16, joint_noise_deg=0.0
        ),
        faults=SMALL_FAULTS,
        seeds=1,
    ),
    "demo": Preset(
        name="demo",
        # Every prefix x all 728 actions, one unperturbed repetition; enough
        # noise-free episodes that the counts of the scripted path outgrow the
        # pseudo-counts.
        pipe=PipeConfig(repetitions=1, joint_noise_deg=0.0, friction_jitter=0.0),
        learn=LearnConfig(
            episodes=2048,
            batch=64,
            max_steps=20,
            joint_noise_deg=0.0,
            counts_capacity=1 << 18,
        ),
        monitor=MonitorConfig(
            iterations=5, episodes=30, max_steps=20, joint_noise_deg=0.0
        ),
        faults=PAPER_FAULTS,
        seeds=1,
    ),
    "paper": Preset(
        name="paper",
        # Every prefix x 728 actions x 10 perturbed repetitions; 100K episodes.
        pipe=PipeConfig(),
        # The warm start replays 50 scripted trajectories, as the reference's
        # 50 recordings.
        learn=LearnConfig(episodes=100_000, batch=4096, max_steps=30, warm_episodes=50),
        monitor=MonitorConfig(
            iterations=10, episodes=50, max_steps=30, joint_noise_deg=2.0
        ),
        faults=PAPER_FAULTS,
        seeds=3,
        # The paper repairs with its δ schedule (0.2, 0.1, 0.05, 0.01).
        schedules=("paper",),
        # The paper's runs: 10 × 50 (action 579), 20 × 60 (579 and 337); the
        # others 30 or 60 episodes an iteration: 60 where its table counts 60
        # (both elbow encoders), 30 where it counts 30 (both shoulder laterals)
        # and where it does not say; 10 iterations where it does not say.
        case_sizes=(
            ("action:top1", 10, 50),
            ("action:top2", 20, 60),
            ("actuator:left_ankle_swing", 10, 30),
            ("actuator:left_elbow", 10, 30),
            ("actuator:both_elbows", 10, 30),
            ("actuator:both_shoulder_laterals", 10, 30),
            ("encoder:both_elbows", 10, 60),
            ("encoder:both_shoulder_laterals", 10, 30),
        ),
    ),
}

NAMES = tuple(sorted(PRESETS))


def get(name: str) -> Preset:
    """The preset called `name` (ValueError naming the known ones otherwise)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"no preset {name!r} (presets: {', '.join(NAMES)})") from None
