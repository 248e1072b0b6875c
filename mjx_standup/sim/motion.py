"""How an action is executed: servo setpoint trajectories, as a motion engine plays.

An action of the paper's vocabulary moves each commanded joint group by one
increment (30° by default) or leaves it. A real Bioloid does not jump its servo
targets: its motion engine moves every joint's *setpoint* at a moving speed, with
acceleration ramps of about a quarter second (32 ticks of 8 ms), and a joint whose
next step continues in the same direction keeps its speed through the keyframe
instead of stopping there (docs/ROBOT.md, "Motion engine"). We do the same:

- Each action adds its increments to the joints' commanded *goals* (the position
  the servo is told to reach). `increments="measured"` instead adds them to the
  measured angles, the reference implementation's rule.
- Every physics step, each joint's setpoint moves toward its goal with a
  time-optimal trapezoidal profile: speed at most `speed`, speed changes at most
  `speed / ramp` per second, and it slows down only as late as it must to stop at
  the goal. `setpoint_step` is that recurrence, written once for NumPy and JAX so
  that both backends compute the same setpoints.
- An action lasts `periods` control periods of 50 ms (`periods=0`: the paper's
  rule, until the setpoints have arrived and the observation changed by less
  than 0.01 between two periods, at most 20 periods). With a fixed duration
  shorter than a whole move, a joint is still moving when the next action starts,
  and if that action continues the same way the goal moves on before the setpoint
  has slowed down: the speed carries through, as in the motion engine. Nothing
  looks ahead at the next action.

The setpoint state (position, velocity, goal) is part of the environment state; the
observation stays the paper's 25 values.
"""

from __future__ import annotations

import dataclasses
import math

from mjx_standup.sim import constants as C

# The AX-12A's no-load speed at 12 V (docs/ROBOT.md): no setpoint may move faster.
MAX_SPEED = 6.18


@dataclasses.dataclass(frozen=True)
class MotionConfig:
    """Static settings of action execution (they fix loop counts, so not swept)."""

    step_deg: float = 30.0  # one action unit (the paper's 30°)
    speed: float = MAX_SPEED / 2  # rad/s: the speed at half the stall torque
    ramp: float = 0.256  # s, time to reach `speed` from rest (32 ticks of 8 ms)
    periods: int = 0  # control periods per action; 0 = until settled (paper)
    increments: str = "goal"  # "goal" (motion engine) or "measured" (reference)

    def __post_init__(self):
        if not (math.isfinite(self.step_deg) and 0 < self.step_deg <= 90):
            raise ValueError(f"step_deg must be in (0, 90], got {self.step_deg}")
        if not (math.isfinite(self.speed) and 0 < self.speed <= MAX_SPEED):
            raise ValueError(
                f"speed must be in (0, {MAX_SPEED}] rad/s (the AX-12A's no-load "
                f"speed), got {self.speed}"
            )
        if not (math.isfinite(self.ramp) and 0 < self.ramp <= 2.0):
            raise ValueError(f"ramp must be in (0, 2] s, got {self.ramp}")
        if not (isinstance(self.periods, int) and 0 <= self.periods <= C.MAX_PERIODS):
            raise ValueError(
                f"periods must be an integer in 0..{C.MAX_PERIODS} "
                f"(0 = until settled), got {self.periods!r}"
            )
        if self.increments not in ("goal", "measured"):
            raise ValueError(
                f"increments must be 'goal' or 'measured', got {self.increments!r}"
            )

    @property
    def step_rad(self) -> float:
        return math.radians(self.step_deg)

    @property
    def accel(self) -> float:
        return self.speed / self.ramp

    @property
    def settle(self) -> bool:
        """True when an action lasts until the robot settles (the paper's rule)."""
        return self.periods == 0

    @property
    def max_periods(self) -> int:
        return C.MAX_PERIODS if self.settle else self.periods

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> MotionConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown motion settings: {', '.join(unknown)}")
        return cls(**d)


# The paper's execution, kept as an option: targets jump by 30° from the measured
# angles (the speed cap is then the servo's own), until settled, ≤ 20 periods.
PAPER = MotionConfig(speed=MAX_SPEED, ramp=0.01, periods=0, increments="measured")


def setpoint_step(xp, p, v, goal, speed, accel, dt):
    """One physics step of the trapezoidal setpoint generator, elementwise.

    p, v: setpoint position and velocity; goal: where it must stop. The desired
    velocity points at the goal, capped by `speed` and by the fastest speed from
    which braking at `accel`, one step at a time, still stops on the goal
    (the discrete form of sqrt(2·accel·distance)); the velocity moves toward it
    by at most accel·dt, and the position by the new velocity times dt. A
    setpoint that reaches the goal within a step at a speed it could brake from
    lands on it and stops; one that comes too fast (its goal moved back) passes
    and returns.
    """
    err = goal - p
    dist = xp.abs(err)
    brake = accel * dt
    stop = brake * (xp.sqrt(0.25 + 2.0 * dist / (brake * dt)) - 0.5)
    want = xp.sign(err) * xp.minimum(speed, stop)
    v2 = v + xp.clip(want - v, -brake, brake)
    move = v2 * dt
    arrive = (
        (xp.abs(move) >= dist) & (move * err >= 0) & (xp.abs(v2) <= stop + brake)
    ) | (dist < 1e-12)
    return xp.where(arrive, goal, p + move), xp.where(arrive, 0.0, v2)


def command(xp, cfg: MotionConfig, goal, q, dq, gain, lo, hi, commanded):
    """The joints' new goals [18] after an action.

    goal: the current goals; q: measured angles; dq: the action's increments per
    joint in units (-1, 0, 1); gain: a partial fault's fraction; commanded: 1 for
    the 12 joints of the six groups, 0 for the held joints (whose goal stays 0).
    """
    step = cfg.step_rad * dq * gain
    if cfg.increments == "goal":
        new = xp.where(dq != 0, goal + step, goal)
    else:  # the reference: every commanded joint's target from its measured angle
        new = q + step
    return xp.clip(xp.where(commanded > 0, new, 0.0), lo, hi)
