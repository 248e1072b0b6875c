"""The scripted stand-up sequence for this MJCF, in the paper's action vocabulary.

STATUS: not yet a stand-up. The sequence below is the best found so far (by hand,
with sweeps/explore_standup.py, and by the search in sweeps/design_standup.py): it
sits the robot up on its arms (shoulder_lateral +90°, hip_swing +90°), draws the
feet in (knee +90°) and pushes the torso forward with the arms into a deep squat
(hip 143°, knee 147°, torso 20° from upright, torso origin at 0.15 m). From there
every tried continuation falls back: the centre of mass stays 8 cm behind the feet
(the soles reach only 5 cm either side of the ankle) while the hip and knee are at
their limits. See the sim issue's note for what was measured.
"""

from __future__ import annotations

from mjx_standup.sim.actions import encode

# (shoulder_swing, shoulder_lateral, elbow, hip_swing, knee, ankle_swing) per step.
SCRIPTED_VECTORS = (
    (0, 1, 0, 1, 0, 0),  # 1-3: arms press into the floor, hips flex: sit up on the arms
    (0, 1, 0, 1, 0, 0),
    (0, 1, 0, 1, 0, 0),
    (0, 0, 0, 0, 1, 0),  # 4-6: knees flex, feet slide towards the seat
    (0, 0, 0, 0, 1, 0),
    (0, 0, 0, 0, 1, 0),
    (1, 0, 0, 1, 1, 0),  # 7-8: arms push the torso forward into a deep squat
    (1, 0, 0, 1, 1, 0),
)
SCRIPTED = tuple(int(encode(v)) for v in SCRIPTED_VECTORS)
