<!--
  SO-100 (SO-ARM100) arm for smolmem's MuJoCo twin.

  Kinematics (body offsets, joint axes, joint ranges) and inertials follow the SO-ARM100
  description in MuJoCo Menagerie (trs_so_arm100, 2025-06 joint-limit revision). Two changes make
  a joint angle here equal the angle LeRobot's so100_follower reports with use_degrees=True:
  each joint's zero is moved to the middle of its range (LeRobot's calibration defines degree
  zero as mid-range), by folding the offset into the child body's orientation, and the
  shoulder_pan axis is flipped so that positive pan turns the same way as on the SO-101.
  Joint names are LeRobot's. Geometry is primitive (capsules and boxes): kinematics and contact
  surfaces stay right and rendering is much cheaper than the meshes.
  Written for smolmem; Apache-2.0.
-->
<mujoco model="so100">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="so100">
      <joint type="hinge" damping="0.6" frictionloss="0.1" armature="0.1"/>
      <position kp="50" dampratio="1" forcerange="-3.5 3.5"/>
      <geom contype="0" conaffinity="0" density="0" group="2" material="so100_plastic"/>
      <default class="so100_servo">
        <geom type="box" material="so100_servo"/>
      </default>
      <default class="so100_jaw">
        <geom type="box" contype="1" conaffinity="1" condim="4" friction="1.5 0.02 0.002" solref="0.004 1"
              material="so100_jaw" group="2"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="so100_plastic" rgba="1.0 0.331 0.0 1.0" specular="0.1"/>
    <material name="so100_servo" rgba="0.1 0.1 0.1 1" specular="0.2"/>
    <material name="so100_jaw" rgba="0.9 0.3 0.0 1"/>
  </asset>

  <worldbody>
    <body name="base" childclass="so100">
      <geom name="base_plate" type="box" pos="0 -0.03 0.004" size="0.045 0.05 0.004"/>
      <geom name="base_servo" class="so100_servo" pos="0 -0.045 0.01" size="0.0225 0.018 0.01"/>
      <body name="shoulder" pos="0 -0.0452 0.0165" quat="0.707105 0.707108 0 0">
        <inertial pos="-9.07886e-05 0.0590972 0.031089" quat="0.363978 0.441169 -0.623108 0.533504" mass="0.119226"
                  diaginertia="5.94278e-05 5.89975e-05 3.13712e-05"/>
        <joint name="shoulder_pan" axis="0 -1 0" range="-1.91986 1.91986"/>
        <geom name="shoulder_bracket" type="capsule" size="0.018" fromto="0 0.005 0 0 0.1025 0.0306"/>
        <geom name="shoulder_servo" class="so100_servo" pos="0 0.1025 0.0306" size="0.0225 0.0175 0.018"/>
        <body name="upper_arm" pos="0 0.1025 0.0306" euler="-0.0022 0 0">
          <inertial pos="-1.72052e-05 0.0701802 0.00310545" quat="0.50104 0.498994 -0.493562 0.50632" mass="0.162409"
                    diaginertia="0.000213312 0.000167164 7.01522e-05"/>
          <joint name="shoulder_lift" axis="1 0 0" range="-1.7472 1.7472"/>
          <geom name="upper_arm_link" type="capsule" size="0.014" fromto="0 0 0 0 0.11257 0.028"/>
          <geom name="elbow_servo" class="so100_servo" pos="0 0.11257 0.028" size="0.0175 0.0225 0.018"/>
          <body name="lower_arm" pos="0 0.11257 0.028" euler="-0.0877 0 0">
            <inertial pos="-0.00339604 0.00137796 0.0768007" quat="0.701995 0.0787996 0.0645626 0.704859"
                      mass="0.147968" diaginertia="0.000138803 0.000107748 4.84242e-05"/>
            <joint name="elbow_flex" axis="1 0 0" range="-1.6579 1.6579"/>
            <geom name="lower_arm_link" type="capsule" size="0.013" fromto="0 0 0 0 0.0052 0.1349"/>
            <geom name="wrist_servo" class="so100_servo" pos="0 0.0052 0.1349" size="0.0175 0.018 0.0225"/>
            <body name="wrist" pos="0 0.0052 0.1349" euler="-1.57079 0 0">
              <inertial pos="-0.00852653 -0.0352279 -2.34622e-05" quat="-0.0522806 0.705235 0.0549524 0.704905"
                        mass="0.0661321" diaginertia="3.45403e-05 2.39041e-05 1.94704e-05"/>
              <joint name="wrist_flex" axis="1 0 0" range="-1.65806 1.65806"/>
              <geom name="wrist_link" type="capsule" size="0.013" fromto="0 0 0 0 -0.045 0"/>
              <geom name="roll_servo" class="so100_servo" pos="0 -0.045 0" size="0.018 0.0175 0.0225"/>
              <body name="gripper" pos="0 -0.0601 0" euler="0 1.57079 0">
                <inertial pos="0.00552377 -0.0280167 0.000483583" quat="0.41836 0.620891 -0.350644 0.562599"
                          mass="0.0929859" diaginertia="5.03136e-05 4.64098e-05 2.72961e-05"/>
                <joint name="wrist_roll" axis="0 1 0" range="-2.79253 2.79253"/>
                <geom name="gripper_body" type="box" pos="0 -0.02 0" size="0.022 0.022 0.02"/>
                <geom name="fixed_jaw" class="so100_jaw" pos="0.0115 -0.075 0" size="0.0035 0.031 0.008"/>
                <site name="tcp" pos="-0.0045 -0.094 0" xyaxes="-1 0 0 0 0 -1" size="0.004" group="4" rgba="1 0 0 1"/>
                <camera name="wrist" pos="0 -0.05 0.045" xyaxes="-1 0 0 0 -0.514 0.857" fovy="75"/>
                <body name="moving_jaw" pos="-0.0202 -0.0244 0" quat="1.34924e-11 -3.67321e-06 1 -3.67321e-06">
                  <inertial pos="-0.00161745 -0.0303473 0.000449646" quat="0.696562 0.716737 -0.0239844 -0.0227026"
                            mass="0.0202444" diaginertia="1.11265e-05 8.99651e-06 2.99548e-06"/>
                  <joint name="gripper" axis="0 0 1" range="-0.174533 1.74533"/>
                  <geom name="moving_jaw_link" type="capsule" size="0.005" fromto="0 0 0 -0.008 -0.045 0"/>
                  <geom name="moving_jaw" class="so100_jaw" pos="-0.0105 -0.065 0" size="0.0035 0.022 0.008"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="base" body2="shoulder"/>
  </contact>

  <actuator>
    <position class="so100" name="shoulder_pan" joint="shoulder_pan" ctrlrange="-1.91986 1.91986"/>
    <position class="so100" name="shoulder_lift" joint="shoulder_lift" ctrlrange="-1.7472 1.7472"/>
    <position class="so100" name="elbow_flex" joint="elbow_flex" ctrlrange="-1.6579 1.6579"/>
    <position class="so100" name="wrist_flex" joint="wrist_flex" ctrlrange="-1.65806 1.65806"/>
    <position class="so100" name="wrist_roll" joint="wrist_roll" ctrlrange="-2.79253 2.79253"/>
    <position class="so100" name="gripper" joint="gripper" ctrlrange="-0.174533 1.74533"/>
  </actuator>
</mujoco>
