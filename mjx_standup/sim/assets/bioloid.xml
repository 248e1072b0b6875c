<!--
  ROBOTIS Bioloid Premium "Type A", 18 x AX-12A, for MuJoCo / MJX.
  Written for mjx-standup; every number's source and tolerance is in docs/ROBOT.md (tags
  in brackets name its sources).

  Frames: x forward, y left, z up; the torso origin is the midpoint of the two shoulder-swing
  axes; the zero pose is the T-pose (legs straight, arms straight out sideways) [DX][VL].
  Joint positions are the [VL]/[RK] baseline (hip spacing 0.0385; [DX] has 0.033).

  Sign convention (ours, documented in sim/constants.py): left joint axes are the mirror
  images of the right ones, so the SAME angle on both sides gives a left/right-symmetric
  posture. Pitch joints: hip_swing > 0 flexes the hip (thigh forward), knee > 0 flexes the
  knee, ankle_swing > 0 lifts the toes, shoulder_swing > 0 rolls the arm forward about its
  long axis in the T-pose. Converting to servo units: see sim/constants.py SERVO_SIGN.

  Collision geometry is chosen for MJX speed: capsules for limbs, boxes for chest, pelvis,
  head and soles. Floor contacts use contype/conaffinity; self-collisions are an explicit
  list of <pair>s between non-adjacent links, physically simulated (not only detected).
-->
<mujoco model="bioloid">
  <compiler angle="radian" autolimits="true"/>
  <!-- Joint ranges cover the manufacturer's motion file [RK] (docs/ROBOT.md, "Frames and
       joints"): hip lateral to -1.34, ankle swing to 1.73, ankle lateral to 1.12, elbow
       to -1.83 rad. -->
  <option timestep="0.002" integrator="implicitfast" cone="pyramidal" iterations="4"
          ls_iterations="8">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <!-- AX-12A [EM], values derived in docs/ROBOT.md "The AX-12A servo" (EST):
         damping 0.25 = stall torque / no-load speed, armature 0.003, friction loss 0.02. -->
    <joint type="hinge" damping="0.25" armature="0.003" frictionloss="0.02"/>
    <!-- kp = 1.5 N m / ((1 + 32) * 0.00512 rad) ~ 9 (compliance slope 32), force limited to
         the 1.5 N m stall torque at 12 V. -->
    <position kp="9" forcerange="-1.5 1.5" inheritrange="1"/>
    <geom contype="1" conaffinity="0" condim="3" friction="0.9 0.005 0.0001"
          solref="0.004 1" density="0" rgba="0.25 0.25 0.3 1"/>
    <default class="noncolliding">
      <geom contype="0" conaffinity="0" rgba="0.8 0.8 0.82 1"/>
    </default>
    <default class="servo_pitch_leg">
      <joint range="-0.6 2.5"/>
    </default>
  </default>

  <visual>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.9 0.9 0.88" rgb2="0.78 0.78 0.76"
             width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.05"/>
  </asset>

  <worldbody>
    <light pos="0 -0.6 1.2" dir="0 0.4 -1" diffuse="0.9 0.9 0.9"/>
    <geom name="floor" type="plane" size="2 2 0.05" material="grid" contype="0"
          conaffinity="1" friction="0.9 0.005 0.0001"/>
    <camera name="side" pos="0.05 -0.75 0.28" xyaxes="1 0 0 0 0.3 1" mode="fixed"/>

    <!-- Supine start: rotated -90 deg about y (body x up, head towards -x);
         the back of the chest box lies on the floor. sim/base.py sets the pose. -->
    <body name="torso" pos="0 0 0.066" quat="0.7071068 0 -0.7071068 0">
      <freejoint name="root"/>
      <!-- Torso 0.45 kg (EST, range 0.40-0.50): servos 1, 2, 7, 8, CM-510, battery, frames. -->
      <geom name="chest" type="box" size="0.04525 0.0515 0.03175" pos="-0.019 0 -0.015"
            mass="0.30"/>
      <geom name="pelvis" type="box" size="0.0325 0.0495 0.0215" pos="-0.006 0 -0.065"
            mass="0.10"/>
      <!-- Premium head shell (front + rear skins): 0.081 deep x 0.062 wide x 0.067 tall
           [VL STL][DER], its base where the AX-S1 box's was, which puts the top of the
           head 0.378 m above the soles (the kit's estimated 0.37-0.38 m). Supine, its
           back stays 12 mm above the floor; a head that touches the floor is a fall. -->
      <geom name="head" type="box" size="0.0405 0.031 0.0335" pos="-0.012 0 0.0505"
            mass="0.05" rgba="0.2 0.35 0.7 1"/>
      <site name="imu" pos="0 0 0"/>

      <!-- ===== right arm ===== -->
      <body name="right_shoulder" pos="0 -0.032 0">
        <joint name="right_shoulder_swing_joint" axis="0 -1 0" range="-2.6 2.6"/>
        <geom class="noncolliding" type="sphere" size="0.015" pos="0.006 -0.0375 0"
              mass="0.01125"/>
        <body name="right_upper_arm" pos="0.014 -0.044 0">
          <joint name="right_shoulder_lateral_joint" axis="0 0 -1" range="-2.6 2.6"/>
          <geom name="right_upper_arm" type="capsule" fromto="0 -0.008 0 0 -0.058 0"
                size="0.019" mass="0.0692"/>
          <body name="right_lower_arm" pos="0 -0.0675 0">
            <joint name="right_elbow_joint" axis="0 0 -1" range="-1.83 1.8"/>
            <geom name="right_lower_arm" type="capsule" fromto="0 -0.012 0 0 -0.082 0"
                  size="0.017" mass="0.0718"/>
            <site name="right_hand" pos="0 -0.0985 0"/>
          </body>
        </body>
      </body>

      <!-- ===== left arm (mirror image) ===== -->
      <body name="left_shoulder" pos="0 0.032 0">
        <joint name="left_shoulder_swing_joint" axis="0 -1 0" range="-2.6 2.6"/>
        <geom class="noncolliding" type="sphere" size="0.015" pos="0.006 0.0375 0"
              mass="0.01125"/>
        <body name="left_upper_arm" pos="0.014 0.044 0">
          <joint name="left_shoulder_lateral_joint" axis="0 0 1" range="-2.6 2.6"/>
          <geom name="left_upper_arm" type="capsule" fromto="0 0.008 0 0 0.058 0"
                size="0.019" mass="0.0692"/>
          <body name="left_lower_arm" pos="0 0.0675 0">
            <joint name="left_elbow_joint" axis="0 0 1" range="-1.83 1.8"/>
            <geom name="left_lower_arm" type="capsule" fromto="0 0.012 0 0 0.082 0"
                  size="0.017" mass="0.0718"/>
            <site name="left_hand" pos="0 0.0985 0"/>
          </body>
        </body>
      </body>

      <!-- ===== right leg ===== -->
      <body name="right_hip_twist" pos="0 -0.0385 -0.0655">
        <joint name="right_hip_twist_joint" axis="0 0 1" range="-0.8 0.8"/>
        <geom class="noncolliding" type="sphere" size="0.012" pos="-0.02 0 -0.041"
              mass="0.01475"/>
        <body name="right_hip" pos="0 0 -0.05">
          <joint name="right_hip_lateral_joint" axis="1 0 0" range="-1.34 0.8"/>
          <geom class="noncolliding" type="sphere" size="0.02" pos="-0.02 0 -0.0135"
                mass="0.12329"/>
          <body name="right_thigh" pos="0 0 0">
            <joint name="right_hip_swing_joint" class="servo_pitch_leg" axis="0 -1 0"/>
            <geom name="right_thigh" type="capsule" fromto="0 0 -0.018 -0.0145 0 -0.06"
                  size="0.021" mass="0.02891"/>
            <body name="right_shin" pos="-0.0145 0 -0.075">
              <joint name="right_knee_joint" axis="0 1 0" range="-0.1 2.6"/>
              <geom name="right_shin" type="capsule" fromto="0 0 -0.012 0.0145 0 -0.056"
                    size="0.021" mass="0.07906"/>
              <body name="right_ankle" pos="0.0145 0 -0.071">
                <joint name="right_ankle_swing_joint" axis="0 -1 0" range="-1.6 1.73"/>
                <geom class="noncolliding" type="sphere" size="0.02" pos="-0.017 0 0.013"
                      mass="0.12329"/>
                <body name="right_foot" pos="0 0 0">
                  <joint name="right_ankle_lateral_joint" axis="1 0 0" range="-0.8 1.12"/>
                  <!-- F12 sole: 0.101 x 0.061 x 0.009, centred under the ankle [VL]. -->
                  <geom name="right_foot" type="box" size="0.0505 0.0305 0.0045"
                        pos="0 0 -0.0277" mass="0.05" rgba="0.15 0.15 0.18 1"/>
                  <site name="right_sole" pos="0 0 -0.0322"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <!-- ===== left leg (mirror image) ===== -->
      <body name="left_hip_twist" pos="0 0.0385 -0.0655">
        <joint name="left_hip_twist_joint" axis="0 0 -1" range="-0.8 0.8"/>
        <geom class="noncolliding" type="sphere" size="0.012" pos="-0.02 0 -0.041"
              mass="0.01475"/>
        <body name="left_hip" pos="0 0 -0.05">
          <joint name="left_hip_lateral_joint" axis="-1 0 0" range="-1.34 0.8"/>
          <geom class="noncolliding" type="sphere" size="0.02" pos="-0.02 0 -0.0135"
                mass="0.12329"/>
          <body name="left_thigh" pos="0 0 0">
            <joint name="left_hip_swing_joint" class="servo_pitch_leg" axis="0 -1 0"/>
            <geom name="left_thigh" type="capsule" fromto="0 0 -0.018 -0.0145 0 -0.06"
                  size="0.021" mass="0.02891"/>
            <body name="left_shin" pos="-0.0145 0 -0.075">
              <joint name="left_knee_joint" axis="0 1 0" range="-0.1 2.6"/>
              <geom name="left_shin" type="capsule" fromto="0 0 -0.012 0.0145 0 -0.056"
                    size="0.021" mass="0.07906"/>
              <body name="left_ankle" pos="0.0145 0 -0.071">
                <joint name="left_ankle_swing_joint" axis="0 -1 0" range="-1.6 1.73"/>
                <geom class="noncolliding" type="sphere" size="0.02" pos="-0.017 0 0.013"
                      mass="0.12329"/>
                <body name="left_foot" pos="0 0 0">
                  <joint name="left_ankle_lateral_joint" axis="-1 0 0" range="-0.8 1.12"/>
                  <geom name="left_foot" type="box" size="0.0505 0.0305 0.0045"
                        pos="0 0 -0.0277" mass="0.05" rgba="0.15 0.15 0.18 1"/>
                  <site name="left_sole" pos="0 0 -0.0322"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- Self-collision pairs between non-adjacent links (physically simulated). -->
  <contact>
    <pair name="sc_rforearm_chest" geom1="right_lower_arm" geom2="chest"/>
    <pair name="sc_lforearm_chest" geom1="left_lower_arm" geom2="chest"/>
    <pair name="sc_rforearm_pelvis" geom1="right_lower_arm" geom2="pelvis"/>
    <pair name="sc_lforearm_pelvis" geom1="left_lower_arm" geom2="pelvis"/>
    <pair name="sc_rforearm_head" geom1="right_lower_arm" geom2="head"/>
    <pair name="sc_lforearm_head" geom1="left_lower_arm" geom2="head"/>
    <pair name="sc_rforearm_rthigh" geom1="right_lower_arm" geom2="right_thigh"/>
    <pair name="sc_lforearm_lthigh" geom1="left_lower_arm" geom2="left_thigh"/>
    <pair name="sc_rforearm_rshin" geom1="right_lower_arm" geom2="right_shin"/>
    <pair name="sc_lforearm_lshin" geom1="left_lower_arm" geom2="left_shin"/>
    <pair name="sc_forearms" geom1="right_lower_arm" geom2="left_lower_arm"/>
    <pair name="sc_thighs" geom1="right_thigh" geom2="left_thigh"/>
    <pair name="sc_shins" geom1="right_shin" geom2="left_shin"/>
    <pair name="sc_feet" geom1="right_foot" geom2="left_foot"/>
    <pair name="sc_rshin_chest" geom1="right_shin" geom2="chest"/>
    <pair name="sc_lshin_chest" geom1="left_shin" geom2="chest"/>
    <pair name="sc_rfoot_pelvis" geom1="right_foot" geom2="pelvis"/>
    <pair name="sc_lfoot_pelvis" geom1="left_foot" geom2="pelvis"/>
  </contact>

  <actuator>
    <position name="right_shoulder_swing" joint="right_shoulder_swing_joint"/>
    <position name="left_shoulder_swing" joint="left_shoulder_swing_joint"/>
    <position name="right_shoulder_lateral" joint="right_shoulder_lateral_joint"/>
    <position name="left_shoulder_lateral" joint="left_shoulder_lateral_joint"/>
    <position name="right_elbow" joint="right_elbow_joint"/>
    <position name="left_elbow" joint="left_elbow_joint"/>
    <position name="right_hip_twist" joint="right_hip_twist_joint"/>
    <position name="left_hip_twist" joint="left_hip_twist_joint"/>
    <position name="right_hip_lateral" joint="right_hip_lateral_joint"/>
    <position name="left_hip_lateral" joint="left_hip_lateral_joint"/>
    <position name="right_hip_swing" joint="right_hip_swing_joint"/>
    <position name="left_hip_swing" joint="left_hip_swing_joint"/>
    <position name="right_knee" joint="right_knee_joint"/>
    <position name="left_knee" joint="left_knee_joint"/>
    <position name="right_ankle_swing" joint="right_ankle_swing_joint"/>
    <position name="left_ankle_swing" joint="left_ankle_swing_joint"/>
    <position name="right_ankle_lateral" joint="right_ankle_lateral_joint"/>
    <position name="left_ankle_lateral" joint="left_ankle_lateral_joint"/>
  </actuator>

  <sensor>
    <framequat name="torso_quat" objtype="site" objname="imu"/>
  </sensor>
</mujoco>
