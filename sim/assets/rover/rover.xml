<!--
  fetchbench rover: a parked six-wheel rover with a NavCam mast and a 6-DoF
  sample-fetch arm with a parallel-jaw gripper and a wrist camera.

  Robot only (menagerie layout): the scene (ground, light, sky, tubes) is added
  by sim.scene. Frame: origin on the ground under the chassis centre, +X
  forward, +Z up. Mast height, stereo baseline, tilt, field of view and
  resolution are set from the scenario by sim.rover; the values here are the
  1.0 m / 0.20 m preset.

  Classes: `visual` (group 2, no contacts, massless) and `collision`
  (group 3, primitives only).
-->
<mujoco model="fetchbench_rover">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10" noslip_iterations="5"/>

  <default>
    <default class="rover">
      <joint damping="2" armature="0.05"/>
      <geom solref="0.004 1" solimp="0.95 0.99 0.001 0.5 2"/>
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" density="0" material="rover_body"/>
      </default>
      <default class="collision">
        <geom group="3" rgba="0.3 0.8 0.3 0.4" density="800"/>
        <default class="pad">
          <geom friction="1.2 0.02 0.001" condim="4" priority="1"
                solref="0.003 1" solimp="0.95 0.99 0.0005 0.5 2"/>
        </default>
      </default>
      <default class="big_joint">
        <joint damping="40" armature="0.2" frictionloss="0.2"/>
        <position kp="900" forcerange="-200 200"/>
      </default>
      <default class="wrist_joint">
        <joint damping="4" armature="0.02" frictionloss="0.02"/>
        <position kp="120" forcerange="-30 30"/>
      </default>
      <!-- Force-limited jaws: closing on a 16 mm tube (target 0, 8 mm short of it) the
           servo asks 3000 x 0.008 = 24 N and is held at its 15 N limit, so each pad
           squeezes with 15 N, within what small electric parallel grippers of this
           stroke give (e.g. 3-40 N, adjustable, for an OnRobot RG2). sim/rover.py's
           PAD_SQUEEZE_N is this number. -->
      <default class="finger">
        <joint type="slide" axis="0 1 0" range="0 0.04" damping="8" armature="0.01"/>
        <position kp="3000" ctrlrange="0 0.04" forcerange="-15 15"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="rover_body" rgba="0.78 0.78 0.74 1" specular="0.3" shininess="0.3"/>
    <material name="rover_dark" rgba="0.16 0.16 0.18 1" specular="0.2" shininess="0.2"/>
    <material name="rover_gold" rgba="0.72 0.58 0.30 1" specular="0.6" shininess="0.6"/>
    <material name="wheel" rgba="0.52 0.52 0.54 1" specular="0.5" shininess="0.4"/>
    <material name="arm" rgba="0.86 0.86 0.84 1" specular="0.4" shininess="0.5"/>
    <material name="joint_ring" rgba="0.25 0.25 0.28 1" specular="0.5" shininess="0.5"/>
    <material name="pad" rgba="0.12 0.12 0.12 1" specular="0.1"/>
    <material name="lens" rgba="0.05 0.05 0.07 1" specular="0.9" shininess="0.9"/>
  </asset>

  <worldbody>
    <body name="rover" childclass="rover">
      <!-- chassis and deck -->
      <geom name="chassis" class="collision" type="box" size="0.40 0.28 0.09" pos="0 0 0.40"/>
      <geom class="visual" type="box" size="0.40 0.28 0.09" pos="0 0 0.40"/>
      <geom class="visual" type="box" size="0.41 0.29 0.006" pos="0 0 0.495" material="rover_dark"/>
      <geom class="visual" type="box" size="0.12 0.10 0.04" pos="0.18 -0.14 0.53" material="rover_gold"/>
      <geom class="visual" type="box" size="0.10 0.08 0.03" pos="-0.22 0.15 0.52"/>
      <!-- power source at the back -->
      <geom name="rtg" class="collision" type="cylinder" size="0.09 0.17" pos="-0.47 0 0.55" euler="0 -1.0 0"/>
      <geom class="visual" type="cylinder" size="0.09 0.17" pos="-0.47 0 0.55" euler="0 -1.0 0" material="rover_dark"/>
      <!-- rocker-bogie and wheels -->
      <geom class="visual" type="box" size="0.36 0.015 0.02" pos="0 0.31 0.27" material="rover_dark"/>
      <geom class="visual" type="box" size="0.36 0.015 0.02" pos="0 -0.31 0.27" material="rover_dark"/>
      <geom class="visual" type="box" size="0.015 0.015 0.07" pos="0.33 0.31 0.20" material="rover_dark"/>
      <geom class="visual" type="box" size="0.015 0.015 0.07" pos="0 0.31 0.20" material="rover_dark"/>
      <geom class="visual" type="box" size="0.015 0.015 0.07" pos="-0.33 0.31 0.20" material="rover_dark"/>
      <geom class="visual" type="box" size="0.015 0.015 0.07" pos="0.33 -0.31 0.20" material="rover_dark"/>
      <geom class="visual" type="box" size="0.015 0.015 0.07" pos="0 -0.31 0.20" material="rover_dark"/>
      <geom class="visual" type="box" size="0.015 0.015 0.07" pos="-0.33 -0.31 0.20" material="rover_dark"/>
      <geom name="wheel_fl" class="collision" type="cylinder" size="0.13 0.05" pos="0.33 0.37 0.13" euler="1.5708 0 0"/>
      <geom name="wheel_ml" class="collision" type="cylinder" size="0.13 0.05" pos="0 0.37 0.13" euler="1.5708 0 0"/>
      <geom name="wheel_rl" class="collision" type="cylinder" size="0.13 0.05" pos="-0.33 0.37 0.13" euler="1.5708 0 0"/>
      <geom name="wheel_fr" class="collision" type="cylinder" size="0.13 0.05" pos="0.33 -0.37 0.13" euler="1.5708 0 0"/>
      <geom name="wheel_mr" class="collision" type="cylinder" size="0.13 0.05" pos="0 -0.37 0.13" euler="1.5708 0 0"/>
      <geom name="wheel_rr" class="collision" type="cylinder" size="0.13 0.05" pos="-0.33 -0.37 0.13" euler="1.5708 0 0"/>
      <geom class="visual" type="cylinder" size="0.13 0.05" pos="0.33 0.37 0.13" euler="1.5708 0 0" material="wheel"/>
      <geom class="visual" type="cylinder" size="0.13 0.05" pos="0 0.37 0.13" euler="1.5708 0 0" material="wheel"/>
      <geom class="visual" type="cylinder" size="0.13 0.05" pos="-0.33 0.37 0.13" euler="1.5708 0 0" material="wheel"/>
      <geom class="visual" type="cylinder" size="0.13 0.05" pos="0.33 -0.37 0.13" euler="1.5708 0 0" material="wheel"/>
      <geom class="visual" type="cylinder" size="0.13 0.05" pos="0 -0.37 0.13" euler="1.5708 0 0" material="wheel"/>
      <geom class="visual" type="cylinder" size="0.13 0.05" pos="-0.33 -0.37 0.13" euler="1.5708 0 0" material="wheel"/>

      <!-- NavCam mast; sim.rover sets its height, the head width and the cameras -->
      <body name="mast" pos="-0.10 0 0.49">
        <geom name="mast_pole" class="collision" type="cylinder" size="0.03 0.22" pos="0 0 0.22"/>
        <geom name="mast_pole_visual" class="visual" type="cylinder" size="0.03 0.22" pos="0 0 0.22"/>
        <body name="navcam_head" pos="0 0 0.51">
          <geom name="head_box" class="collision" type="box" size="0.05 0.15 0.035"/>
          <geom name="head_box_visual" class="visual" type="box" size="0.05 0.15 0.035"/>
          <geom name="lens_left" class="visual" type="cylinder" size="0.018 0.01" pos="0.05 0.10 0" euler="0 1.5708 0" material="lens"/>
          <geom name="lens_right" class="visual" type="cylinder" size="0.018 0.01" pos="0.05 -0.10 0" euler="0 1.5708 0" material="lens"/>
          <!-- MuJoCo cameras look along -z with y up; 35 deg down-tilt -->
          <camera name="navcam_left" pos="0.06 0.10 0" xyaxes="0 -1 0 0.5736 0 0.8192" fovy="45"/>
          <camera name="navcam_right" pos="0.06 -0.10 0" xyaxes="0 -1 0 0.5736 0 0.8192" fovy="45"/>
        </body>
      </body>

      <!-- 6-DoF arm on the front face: yaw, pitch, pitch (elbow), roll, pitch, roll -->
      <body name="arm_base" pos="0.44 -0.16 0.30">
        <geom class="visual" type="box" size="0.03 0.07 0.06" pos="-0.01 0 0" material="joint_ring"/>
        <body name="shoulder" pos="0.05 0 0" gravcomp="1">
          <joint name="shoulder_yaw" class="big_joint" axis="0 0 1" range="-3.05 3.05"/>
          <geom name="shoulder_col" class="collision" type="cylinder" size="0.045 0.05" pos="0 0 0.02"/>
          <geom class="visual" type="cylinder" size="0.045 0.05" pos="0 0 0.02" material="arm"/>
          <body name="upper_arm" pos="0 0 0.07" gravcomp="1">
            <joint name="shoulder_pitch" class="big_joint" axis="0 -1 0" range="-1.2 2.1"/>
            <geom class="visual" type="cylinder" size="0.044 0.042" euler="1.5708 0 0" material="joint_ring"/>
            <geom name="upper_arm_col" class="collision" type="capsule" size="0.035" fromto="0.06 0 0 0.64 0 0"/>
            <geom class="visual" type="capsule" size="0.035" fromto="0 0 0 0.70 0 0" material="arm"/>
            <body name="forearm" pos="0.70 0 0" gravcomp="1">
              <joint name="elbow" class="big_joint" axis="0 -1 0" range="-2.9 0.5"/>
              <geom class="visual" type="cylinder" size="0.042 0.04" euler="1.5708 0 0" material="joint_ring"/>
              <geom name="forearm_col" class="collision" type="capsule" size="0.03" fromto="0.07 0 0 0.61 0 0"/>
              <geom class="visual" type="capsule" size="0.03" fromto="0 0 0 0.65 0 0" material="arm"/>
              <body name="wrist_roll_link" pos="0.65 0 0" gravcomp="1">
                <joint name="wrist_roll" class="wrist_joint" axis="1 0 0" range="-3.1 3.1"/>
                <geom name="wrist_roll_col" class="collision" type="cylinder" size="0.032 0.025" pos="0.025 0 0" euler="0 1.5708 0"/>
                <geom class="visual" type="cylinder" size="0.032 0.025" pos="0.025 0 0" euler="0 1.5708 0" material="joint_ring"/>
                <body name="wrist_pitch_link" pos="0.05 0 0" gravcomp="1">
                  <joint name="wrist_pitch" class="wrist_joint" axis="0 -1 0" range="-2.2 2.2"/>
                  <geom name="wrist_col" class="collision" type="cylinder" size="0.03 0.03" euler="1.5708 0 0"/>
                  <geom class="visual" type="cylinder" size="0.03 0.03" euler="1.5708 0 0" material="arm"/>
                  <body name="gripper" pos="0.045 0 0" gravcomp="1">
                    <joint name="tool_roll" class="wrist_joint" axis="1 0 0" range="-3.1 3.1"/>
                    <geom name="palm_col" class="collision" type="box" size="0.03 0.06 0.025" pos="0.03 0 0"/>
                    <geom class="visual" type="box" size="0.03 0.06 0.025" pos="0.03 0 0" material="arm"/>
                    <geom class="visual" type="box" size="0.012 0.018 0.015" pos="0.03 0 0.04" material="rover_dark"/>
                    <geom class="visual" type="cylinder" size="0.009 0.004" pos="0.044 0 0.04" euler="0 1.5708 0" material="lens"/>
                    <camera name="wrist" pos="0.049 0 0.04" xyaxes="0 -1 0 0 0 1" fovy="58"/>
                    <site name="tcp" pos="0.11 0 0" quat="0.7071068 0 0.7071068 0" size="0.004" group="5"/>
                    <body name="finger_left" pos="0.06 0 0" gravcomp="1">
                      <joint name="finger_left" class="finger"/>
                      <geom name="pad_left" class="pad" type="box" size="0.03 0.006 0.012" pos="0.03 0.006 0"/>
                      <geom class="visual" type="box" size="0.03 0.006 0.012" pos="0.03 0.006 0" material="pad"/>
                      <geom class="visual" type="box" size="0.012 0.01 0.014" pos="0.0 0.014 0" material="arm"/>
                    </body>
                    <body name="finger_right" pos="0.06 0 0" gravcomp="1">
                      <joint name="finger_right" class="finger" axis="0 -1 0"/>
                      <geom name="pad_right" class="pad" type="box" size="0.03 0.006 0.012" pos="0.03 -0.006 0"/>
                      <geom class="visual" type="box" size="0.03 0.006 0.012" pos="0.03 -0.006 0" material="pad"/>
                      <geom class="visual" type="box" size="0.012 0.01 0.014" pos="0.0 -0.014 0" material="arm"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="rover" body2="shoulder"/>
    <exclude body1="rover" body2="upper_arm"/>
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>

  <actuator>
    <position name="shoulder_yaw" joint="shoulder_yaw" class="big_joint" ctrlrange="-3.05 3.05"/>
    <position name="shoulder_pitch" joint="shoulder_pitch" class="big_joint" ctrlrange="-1.2 2.1"/>
    <position name="elbow" joint="elbow" class="big_joint" ctrlrange="-2.9 0.5"/>
    <position name="wrist_roll" joint="wrist_roll" class="wrist_joint" ctrlrange="-3.1 3.1"/>
    <position name="wrist_pitch" joint="wrist_pitch" class="wrist_joint" ctrlrange="-2.2 2.2"/>
    <position name="tool_roll" joint="tool_roll" class="wrist_joint" ctrlrange="-3.1 3.1"/>
    <position name="finger_left" joint="finger_left" class="finger"/>
    <position name="finger_right" joint="finger_right" class="finger"/>
  </actuator>

  <!-- qpos/ctrl order: shoulder_yaw shoulder_pitch elbow wrist_roll wrist_pitch tool_roll finger_left finger_right -->
  <keyframe>
    <!-- home: TCP 0.50 m over (1.35, 0, 0), jaws across X; stow: folded across the front -->
    <key name="home" qpos="0.1839 1.1687 -1.7075 0 -1.032 0.1839 0.035 0.035"
         ctrl="0.1839 1.1687 -1.7075 0 -1.032 0.1839 0.035 0.035"/>
    <key name="stow" qpos="1.5708 -0.3 -2.85 0 0.1 0 0 0" ctrl="1.5708 -0.3 -2.85 0 0.1 0 0 0"/>
  </keyframe>
</mujoco>
