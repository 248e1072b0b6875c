"""The scripted stand-up sequence for this MJCF, in the paper's action vocabulary.

Fourteen coupled 30° steps (REFERENCE.md "Actions") stand the unperturbed robot up
from the supine T-pose to the goal in MuJoCo C and in MJX (tests/test_sim_env.py).
It was derived from the reference's 13-step sequence, whose steps 4-8 it keeps
verbatim (the paper's fault actions 579 and 337 are among them); the knee sign is
flipped because our knees flex forward, and the rise is re-made for this model with
sweeps/explore_standup.py and the searches in sweeps/design_standup.py. The phases:

- 1-3 (475 ×3): shoulder_lateral +90° presses the arms into the floor while the hips
  and knees flex 90°: the robot sits up on its hands.
- 4-8 (579, 337 ×3, 581): the paper's steps 4-8. Hip extension lifts the seat: a
  bridge on hands and feet, feet flat (ankle +60°).
- 9-10 (654, 623): knees flex deeper while the hips and arms throw the torso
  forward, over the feet: the robot flips into a squat on its feet alone.
- 11 (77): hips and elbows flex, knees and ankles extend: it rises.
- 12-14 (45, 253, 37): legs straighten and the arms come back to the T-pose.

STATUS: reliable only unperturbed. Steps 9-10 are a dynamic move: the centre of
mass must cross over the feet on momentum, because at the hip and knee limits a
quasi-static squat still leaves it behind them. With ±2° initial joint noise and
friction ±20 % it reaches the goal in 10 of 64 rollouts in MuJoCo C and in MJX
(sweeps/standup_reliability.py; BENCHMARKS.md); friction alone off by 10 % already
makes it fall back. Single-step and paired-step searches around it (12 perturbed
robots, sweeps/robust_standup.py) found nothing more robust, nor did one extra
step: of the 3,640 sequences with one of the 728 increments inserted before step
8, 9, 10, 11 or 12, none kept the unperturbed goal and none reached the goal on
more than 3 of the 12 robots (this sequence: 4; `--mode insert --first 7 --last
11`, 544 s on 2 cores). The goal rule
(sim/task.py) is not loosened. Rounding matters as much: in float32, 16 identical
unperturbed robots in one MJX batch on a CPU fell back where one robot alone stood
up; in float64 (the command line's default, `mjx_standup.set_dtype`) all 16 stand
up, as in MuJoCo C.
"""

from __future__ import annotations

from mjx_standup.sim.actions import decode

SCRIPTED = (475, 475, 475, 579, 337, 337, 337, 581, 654, 623, 77, 45, 253, 37)
# (shoulder_swing, shoulder_lateral, elbow, hip_swing, knee, ankle_swing) per step.
SCRIPTED_VECTORS = tuple(tuple(int(u) for u in decode(a)) for a in SCRIPTED)
