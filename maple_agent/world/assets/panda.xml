<!--
  Franka Emika Panda with Franka Hand, written for maple-agent from Franka's published
  modified-DH kinematics, joint limits and link masses. Primitives only (no meshes), so it
  loads anywhere and is cheap to simulate.

  Frames: link_i sits at the DH frame of joint i (pos = a_i x + RotX(alpha_i) d_i z,
  quat = RotX(alpha_i)), so every joint turns about its body's z axis. Inertias are those
  of the link's collision primitives scaled to the published mass (diagonal part only).

  Made to be attached into a scene with mujoco.MjSpec.attach: the worldbody holds only the
  robot, all defaults live in panda_* classes, and there is no keyframe (home is recorded in
  maple_agent/world/robot.py).

  Collision: robot geoms have contype=2 conaffinity=1, so the robot never collides with
  itself but does with scene geoms that have contype=1 conaffinity=3. Decorative geoms are
  visual only (contype=conaffinity=0, group 2).

  Arm servos: kv is as high as explicit Euler at dt=0.002 tolerates with 0.1 armature
  (about 1.4x margin at the worst configuration), so the arm is stable whatever integrator
  the scene picks; tracking lags by kv/kp = 20 ms (about 0.02 rad at 1 rad/s).

  Gripper: tendon jaw_width = finger_joint1 + finger_joint2 is the jaw opening in metres;
  actuator "gripper" is a position servo on it (ctrl = commanded width, 0..0.08 m) whose
  force saturates at the hand's 70 N continuous grasp force for any error above 14 mm.
  Its damping is finger joint damping (integrated implicitly, never unstable) and sets the
  closing speed: a full stroke takes about 0.2 s, without bounce.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="panda_arm">
      <joint type="hinge" axis="0 0 1" limited="true" armature="0.1" damping="1"/>
      <geom contype="2" conaffinity="1" group="0" condim="3" rgba="0.93 0.93 0.93 1"/>
      <site group="4" size="0.005" rgba="1 0.2 0.2 1"/>
      <position ctrllimited="true" forcelimited="true" forcerange="-87 87"/>
      <default class="panda_wrist">
        <position forcerange="-12 12"/>
      </default>
      <default class="panda_ring">
        <geom type="cylinder" contype="0" conaffinity="0" group="2" rgba="0.15 0.15 0.15 1"/>
      </default>
      <default class="panda_finger">
        <joint type="slide" axis="0 1 0" range="0 0.04" armature="0.1" damping="300"/>
        <geom type="box" rgba="0.3 0.3 0.3 1"/>
      </default>
      <default class="panda_pad">
        <!-- Inner face at the finger frame's y=0, so pad-to-pad gap == jaw_width. -->
        <geom type="box" size="0.009 0.004 0.009" pos="0 0.004 0.045" condim="4"
              friction="1.5 0.05 0.001" solref="0.004 1" priority="1" rgba="0.1 0.1 0.1 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda_arm" gravcomp="1">
      <inertial mass="2.9" pos="-0.025 0 0.062" diaginertia="0.0076 0.0115 0.0106"/>
      <geom type="cylinder" fromto="0 0 0 0 0 0.14" size="0.07"/>
      <geom type="box" pos="-0.08 0 0.045" size="0.05 0.055 0.045"/>
      <geom class="panda_ring" fromto="0 0 0.136 0 0 0.146" size="0.062"/>
      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <inertial mass="4.97" pos="0 0 -0.11" diaginertia="0.0151 0.0151 0.00895"/>
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom type="cylinder" fromto="0 0 -0.19 0 0 -0.03" size="0.06"/>
        <body name="link2" quat="0.7071068 -0.7071068 0 0" gravcomp="1">
          <inertial mass="0.646" pos="0 -0.062 0" diaginertia="0.00459 0.00108 0.00453"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom type="cylinder" fromto="0 0 -0.06 0 0 0.06" size="0.06"/>
          <geom type="capsule" fromto="0 0 0 0 -0.19 0" size="0.055"/>
          <geom class="panda_ring" fromto="0 0 0.06 0 0 0.064" size="0.045"/>
          <geom class="panda_ring" fromto="0 0 -0.06 0 0 -0.064" size="0.045"/>
          <body name="link3" pos="0 -0.316 0" quat="0.7071068 0.7071068 0 0" gravcomp="1">
            <inertial mass="3.23" pos="0.018 0 -0.033" diaginertia="0.012 0.0155 0.008"/>
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom type="capsule" fromto="0 0 -0.12 0 0 0" size="0.055"/>
            <geom type="capsule" fromto="0 0 0 0.0825 0 0" size="0.055"/>
            <geom class="panda_ring" fromto="0 0 -0.125 0 0 -0.115" size="0.057"/>
            <body name="link4" pos="0.0825 0 0" quat="0.7071068 0.7071068 0 0" gravcomp="1">
              <inertial mass="3.59" pos="-0.024 0.032 0" diaginertia="0.0121 0.00914 0.0152"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom type="cylinder" fromto="0 0 -0.06 0 0 0.06" size="0.055"/>
              <geom type="capsule" fromto="0 0 0 -0.0825 0.11 0" size="0.05"/>
              <geom class="panda_ring" fromto="0 0 0.06 0 0 0.064" size="0.042"/>
              <geom class="panda_ring" fromto="0 0 -0.06 0 0 -0.064" size="0.042"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.7071068 -0.7071068 0 0" gravcomp="1">
                <inertial mass="1.23" pos="0 0 -0.165" diaginertia="0.00875 0.00875 0.00146"/>
                <joint name="joint5" range="-2.8973 2.8973"/>
                <geom type="capsule" fromto="0 0 -0.27 0 0 -0.06" size="0.05"/>
                <geom class="panda_ring" fromto="0 0 -0.28 0 0 -0.27" size="0.052"/>
                <body name="link6" quat="0.7071068 0.7071068 0 0" gravcomp="1">
                  <inertial mass="1.67" pos="0.023 0 0" diaginertia="0.00212 0.0042 0.0039"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom type="cylinder" fromto="0 0 -0.055 0 0 0.055" size="0.05"/>
                  <geom type="capsule" fromto="0 0 0 0.088 0 0" size="0.045"/>
                  <geom class="panda_ring" fromto="0 0 0.055 0 0 0.059" size="0.04"/>
                  <geom class="panda_ring" fromto="0 0 -0.055 0 0 -0.059" size="0.04"/>
                  <body name="link7" pos="0.088 0 0" quat="0.7071068 0.7071068 0 0" gravcomp="1">
                    <inertial mass="0.735" pos="0 0 0.023" diaginertia="0.00171 0.00171 0.000716"/>
                    <joint name="joint7" range="-2.8973 2.8973"/>
                    <geom type="cylinder" fromto="0 0 -0.05 0 0 0.085" size="0.045"/>
                    <geom type="cylinder" fromto="0 0 0.085 0 0 0.107" size="0.032" rgba="0.6 0.6 0.6 1"/>
                    <geom class="panda_ring" fromto="0 0 0.06 0 0 0.072" size="0.047"/>
                    <site name="flange" pos="0 0 0.107"/>
                    <!-- The hand is mounted at the flange turned -pi/4 about its z, as on the real robot. -->
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834" gravcomp="1">
                      <inertial mass="0.73" pos="0 0 0.034" diaginertia="0.00244 0.00033 0.00242"/>
                      <geom type="cylinder" fromto="0 0 0 0 0 0.012" size="0.032" rgba="0.6 0.6 0.6 1"/>
                      <geom type="box" pos="0 0 0.036" size="0.025 0.1 0.024"/>
                      <!-- Wrist camera housing; the camera sits in front of it, off the finger plane. -->
                      <geom class="panda_ring" type="box" pos="0.05 0 0.03" size="0.012 0.03 0.012"/>
                      <!-- TCP between the pads: z = approach, y = closing axis, x = y cross z. -->
                      <site name="tcp" pos="0 0 0.1034"/>
                      <!-- Looks along hand +z; image right = hand +y, image up = hand +x (fingers below view). -->
                      <camera name="wrist" pos="0.05 0 0.043" xyaxes="0 1 0 1 0 0" fovy="65"/>
                      <body name="left_finger" pos="0 0 0.0584" gravcomp="1">
                        <inertial mass="0.015" pos="0 0.014 0.03" diaginertia="4.27e-6 4.22e-6 9.4e-7"/>
                        <joint name="finger_joint1" class="panda_finger"/>
                        <geom class="panda_finger" pos="0 0.0155 0.027" size="0.0095 0.0075 0.027"/>
                        <geom name="left_pad" class="panda_pad"/>
                      </body>
                      <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1" gravcomp="1">
                        <inertial mass="0.015" pos="0 0.014 0.03" diaginertia="4.27e-6 4.22e-6 9.4e-7"/>
                        <joint name="finger_joint2" class="panda_finger"/>
                        <geom class="panda_finger" pos="0 0.0155 0.027" size="0.0095 0.0075 0.027"/>
                        <geom name="right_pad" class="panda_pad"/>
                      </body>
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

  <tendon>
    <fixed name="jaw_width">
      <joint joint="finger_joint1" coef="1"/>
      <joint joint="finger_joint2" coef="1"/>
    </fixed>
  </tendon>

  <equality>
    <!-- finger_joint2 follows finger_joint1, so one actuator on jaw_width drives a symmetric jaw. -->
    <joint name="finger_coupling" joint1="finger_joint2" joint2="finger_joint1" polycoef="0 1 0 0 0"
           solimp="0.95 0.99 0.001" solref="0.005 1"/>
  </equality>

  <actuator>
    <position class="panda_arm" name="actuator1" joint="joint1" kp="4000" kv="80" ctrlrange="-2.8973 2.8973"/>
    <position class="panda_arm" name="actuator2" joint="joint2" kp="4000" kv="80" ctrlrange="-1.7628 1.7628"/>
    <position class="panda_arm" name="actuator3" joint="joint3" kp="3000" kv="60" ctrlrange="-2.8973 2.8973"/>
    <position class="panda_arm" name="actuator4" joint="joint4" kp="3000" kv="60" ctrlrange="-3.0718 -0.0698"/>
    <position class="panda_wrist" name="actuator5" joint="joint5" kp="1500" kv="25" ctrlrange="-2.8973 2.8973"/>
    <position class="panda_wrist" name="actuator6" joint="joint6" kp="1500" kv="25" ctrlrange="-0.0175 3.7525"/>
    <position class="panda_wrist" name="actuator7" joint="joint7" kp="1500" kv="25" ctrlrange="-2.8973 2.8973"/>
    <position class="panda_arm" name="gripper" tendon="jaw_width" kp="5000" ctrlrange="0 0.08"
              forcerange="-70 70"/>
  </actuator>
</mujoco>
