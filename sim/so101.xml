<!--
  SO-101 arm for smolmem's MuJoCo twin.

  Kinematics (body frames, joint axes and joint ranges) and inertials follow TheRobotStudio's
  official SO-101 description ("new calibration" variant, generated from the Onshape model), so
  that a joint angle here is the angle LeRobot's so101_follower reports with use_degrees=True:
  joint zero is the middle of each joint's range, as LeRobot's calibration defines it.
  Geometry is primitive (capsules and boxes) on purpose: it keeps the kinematics and contact
  surfaces right and renders about 10x faster than the 322k-triangle meshes.
  Actuators model the STS3215 servo: a stiff position loop with a torque limit.
  Written for smolmem; Apache-2.0.
-->
<mujoco model="so101">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="so101">
      <joint type="hinge" axis="0 0 1" damping="0.6" frictionloss="0.052" armature="0.028"/>
      <position kp="50" dampratio="1" forcerange="-3.35 3.35"/>
      <geom contype="0" conaffinity="0" density="0" group="2" material="so101_plastic"/>
      <default class="servo">
        <geom type="box" material="so101_servo"/>
      </default>
      <default class="jaw">
        <geom type="box" contype="1" conaffinity="1" condim="4" friction="1.5 0.02 0.002" solref="0.004 1"
              material="so101_jaw" group="2"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="so101_plastic" rgba="1 0.82 0.12 1" specular="0.1"/>
    <material name="so101_servo" rgba="0.1 0.1 0.1 1" specular="0.2"/>
    <material name="so101_jaw" rgba="0.95 0.75 0.1 1"/>
  </asset>

  <worldbody>
    <body name="base" childclass="so101">
      <inertial pos="0.0137179 -5.19711e-05 0.0334843" mass="0.147"
                fullinertia="0.000114686 0.000136117 0.000130364 -4.59787e-07 4.97151e-06 9.75275e-08"/>
      <geom name="base_plate" type="box" pos="0.02 0 0.004" size="0.05 0.045 0.004"/>
      <geom name="base_column" type="cylinder" pos="0.035 0 0.03" size="0.03 0.026"/>
      <geom name="base_servo" class="servo" pos="0.035 0 0.045" size="0.018 0.0225 0.0175"/>
      <body name="shoulder" pos="0.0388353 0 0.0624" quat="0 0 -1 0">
        <joint name="shoulder_pan" range="-1.91986 1.91986"/>
        <inertial pos="-0.0307604 -1.66727e-05 -0.0252713" mass="0.100006"
                  fullinertia="8.3759e-05 8.10403e-05 2.39783e-05 7.55525e-08 -1.16342e-06 1.54663e-07"/>
        <geom name="shoulder_bracket" type="capsule" size="0.016" fromto="0 0 -0.005 -0.0304 -0.0183 -0.0542"/>
        <geom name="shoulder_servo" class="servo" pos="-0.0304 -0.005 -0.0542" size="0.0175 0.018 0.0225"/>
        <body name="upper_arm" pos="-0.0303992 -0.0182778 -0.0542" quat="0.5 -0.5 -0.5 -0.5">
          <joint name="shoulder_lift" range="-1.74533 1.74533"/>
          <inertial pos="-0.0898471 -0.00838224 0.0184089" mass="0.103"
                    fullinertia="4.08002e-05 0.000147318 0.000142487 -1.97819e-05 -4.03016e-08 8.97326e-09"/>
          <geom name="upper_arm_link" type="capsule" size="0.014" fromto="0 0 0.018 -0.11257 -0.028 0.018"/>
          <geom name="elbow_servo" class="servo" pos="-0.11257 -0.028 0.018" size="0.0225 0.018 0.0175"/>
          <body name="lower_arm" pos="-0.11257 -0.028 0" quat="0.707107 0 0 0.707107">
            <joint name="elbow_flex" range="-1.69 1.69"/>
            <inertial pos="-0.0980701 0.00324376 0.0182831" mass="0.104"
                      fullinertia="2.87438e-05 0.000159844 0.00014529 7.41152e-06 1.26409e-06 -4.90188e-08"/>
            <geom name="lower_arm_link" type="capsule" size="0.013" fromto="0 0 0.018 -0.1349 0.0052 0.018"/>
            <geom name="wrist_servo" class="servo" pos="-0.1349 0.0052 0.018" size="0.0225 0.018 0.0175"/>
            <body name="wrist" pos="-0.1349 0.0052 0" quat="0.707107 0 0 -0.707107">
              <joint name="wrist_flex" range="-1.65806 1.65806"/>
              <inertial pos="-0.000103312 -0.0386143 0.0281156" mass="0.079"
                        fullinertia="3.68263e-05 2.5391e-05 2.1e-05 1.7893e-08 -5.28128e-08 3.6412e-06"/>
              <geom name="wrist_link" type="capsule" size="0.013" fromto="0 0 0.018 0 -0.045 0.018"/>
              <geom name="roll_servo" class="servo" pos="0 -0.045 0.018" size="0.018 0.0175 0.0225"/>
              <body name="gripper" pos="0 -0.0611 0.0181" quat="0.0172091 -0.0172091 0.706897 0.706897">
                <joint name="wrist_roll" range="-2.74385 2.84121"/>
                <inertial pos="0.000213627 0.000245138 -0.025187" mass="0.087"
                          fullinertia="2.75087e-05 4.33657e-05 3.45059e-05 -3.35241e-07 -5.7352e-06 -5.17847e-08"/>
                <geom name="gripper_body" type="box" pos="0 0 -0.02" size="0.022 0.02 0.022"/>
                <geom name="fixed_jaw" class="jaw" pos="-0.0095 0 -0.073" size="0.0035 0.009 0.031"/>
                <site name="tcp" pos="0.0065 0 -0.094" xyaxes="1 0 0 0 -1 0" size="0.004" group="4" rgba="1 0 0 1"/>
                <camera name="wrist" pos="0 0.045 -0.05" xyaxes="1 0 0 0 0.857 -0.514" fovy="75"/>
                <body name="moving_jaw" pos="0.0202 0.0188 -0.0234" quat="0.707107 0.707107 0 0">
                  <joint name="gripper" range="-0.174533 1.74533"/>
                  <inertial pos="-0.00157495 -0.0300244 0.0192755" mass="0.012"
                            fullinertia="6.61427e-06 1.89032e-06 5.28738e-06 -3.19807e-07 -5.90717e-09 -1.09945e-07"/>
                  <geom name="moving_jaw_link" type="capsule" size="0.005" fromto="0 0 0.0189 -0.008 -0.045 0.0189"/>
                  <geom name="moving_jaw" class="jaw" pos="-0.0105 -0.065 0.0189" size="0.0035 0.022 0.009"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position class="so101" name="shoulder_pan" joint="shoulder_pan" ctrlrange="-1.91986 1.91986"/>
    <position class="so101" name="shoulder_lift" joint="shoulder_lift" ctrlrange="-1.74533 1.74533"/>
    <position class="so101" name="elbow_flex" joint="elbow_flex" ctrlrange="-1.69 1.69"/>
    <position class="so101" name="wrist_flex" joint="wrist_flex" ctrlrange="-1.65806 1.65806"/>
    <position class="so101" name="wrist_roll" joint="wrist_roll" ctrlrange="-2.74385 2.84121"/>
    <position class="so101" name="gripper" joint="gripper" ctrlrange="-0.174533 1.74533"/>
  </actuator>
</mujoco>
