"""The scripted stand-up sequence for this MJCF, in the paper's action vocabulary.

Thirteen coupled 30° steps, as many as the paper's, stand the robot up from the
supine T-pose to the goal (standing, every joint within 20° of zero) under the
default action execution of sim/motion.py (setpoints at 3.09 rad/s with 0.256 s
ramps, each action until settled, at most 20 control periods: the paper's rule).

Goals of (shoulder_swing, shoulder_lateral, elbow, hip_swing, knee, ankle_swing)
after each step, in degrees:

    1  420  (-30,  30,  0, -30,  30,   0)  arms press into the floor, knees start
    2  445  (-30,  30,  0, -30,  60,   0)
    3  692  (  0,  60,  0, -30,  90,  30)  knees and ankles fold: feet under the seat
    4  688  (  0,  60,  0, -30, 120,  60)
    5  607  (  0,  60,  0, -30, 120,  90)  squat on feet and hands
    6  282  (-30,  60,  0, -30,  90,  90)  the arms push the torso up over the feet
    7  360  (-60,  30,  0, -30,  90,  90)
    8  360  (-90,   0,  0, -30,  90,  90)  crouching on the feet alone
    9  145  (-90, -30,  0,   0,  90,  60)  the torso rises
   10  388  (-90, -60,  0,  30,  90,  60)  standing, knees bent (like Walk Ready)
   11   53  (-60, -30, 30,  30,  60,  30)  straighten: knees and ankles together
   12  260  (-30,   0, 30,   0,  30,  30)
   13   32  (  0,   0,  0,   0,   0,   0)  T-pose: the goal

Each action takes 10-11 control periods (about 0.5 s) to settle.

How it was found (benchmarks/search_standup.py holds the search, and reproduces it):
steps 1-10 track, on the 30° lattice of goals, the manufacturer's stand-up from
supine (ROBOTIS's "B getup" page, docs/ROBOT.md) as its motion engine plays it;
steps 11-13 are the lattice path to the T-pose, chosen among those whose postures
keep the centre of mass within 3 cm of the feet's centre (feet flat), that reached
the goal on every robot of the search's perturbed batch. Neither the paper's 13
steps (made for its V-REP model) nor this project's earlier 14 steps reach the goal
under this execution: the earlier sequence relied on 30° target jumps from the
measured angles, at full servo torque.

Measured (benchmarks/standup_reliability.py, BENCHMARKS.md): 100 % goal at ±2° joint
noise and friction × U(0.8, 1.2), and at ±5° / × U(0.6, 1.4), in MuJoCo C; MJX
agrees robot by robot. It holds for setpoint speeds 2.0-3.09 rad/s and ramps
0.256-0.5 s; at 3.5 rad/s it falls in most robots, and with 30° target jumps from
the measured angles (`motion.PAPER`) in all of them.

The paper's fault actions 579 = (-1,0,0,-1,0,1) and 337 = (0,0,0,-1,0,0) keep their
ids, but neither is a step of this sequence. The paper chose them as the actions its
learned policy executed most often; the fault names `action:top1` and
`action:top2` make that choice on our learned policy, and `sweep --preset paper`
runs them in place of 579 and 579 + 337 (mjx_standup.monitor.catalogue).
"""

from __future__ import annotations

SCRIPTED = (420, 445, 692, 688, 607, 282, 360, 360, 145, 388, 53, 260, 32)
