<!--
  KUKA LBR iiwa 14 R820 with a simple two-finger parallel gripper: compliant-dmp's own model.

  Written from the published figures in shared/reference/iiwa14.md (body chain, masses, CoMs,
  diagonal inertias, joint ranges, torque limits). Collision geometry is primitive (capsules,
  spheres, boxes). This file is the robot only: it is loaded by MuJoCo through scene.xml and
  by Pinocchio (pin.buildModelFromMJCF) for the controller's kinematics, so both see the same
  kinematic and inertial model.

  Conventions
  - Angles in radians. All joint axes are the local z axis (hinges) of each link frame.
  - The seven arm joints are torque driven (motor actuators, gear 1, N*m): the joint impedance
    law is computed by drivers/mujoco/sim.py, not by MuJoCo actuators.
  - Every robot body has gravcomp="1" and every arm joint actuatorgravcomp="true": MuJoCo
    computes the robot's own gravity torques g(q) (data.qfrc_gravcomp) and adds them to the
    actuator torque, so the joint-level actuatorfrcrange bounds the total drive torque
    K(q_des - q) - D qd + g(q) + tau_ff at the iiwa's torque limits.
  - Armature is the reflected rotor inertia (kg*m^2), damping the viscous joint friction
    (N*m*s/rad): estimates, the reference gives no figures for them.
  - Collision bits: robot contype=1 conaffinity=2 (no self collision); environment 2/1;
    free objects 3/3.
  - Sites: "flange" (media flange, 0.045 m along link7 z) and "tcp" (between the finger pads,
    0.105 m beyond the flange, same orientation as the flange).
-->
<mujoco model="iiwa14">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <default class="iiwa">
      <joint type="hinge" axis="0 0 1" damping="0.5" actuatorgravcomp="true"/>
      <geom contype="1" conaffinity="2" condim="3" group="2" friction="0.8 0.005 0.0001" rgba="0.95 0.55 0.1 1"/>
      <site group="4" size="0.01"/>
      <default class="A1"><joint range="-2.96706 2.96706" armature="0.40" actuatorfrcrange="-320 320"/></default>
      <default class="A2"><joint range="-2.0944 2.0944" armature="0.40" actuatorfrcrange="-320 320"/></default>
      <default class="A3"><joint range="-2.96706 2.96706" armature="0.20" actuatorfrcrange="-176 176"/></default>
      <default class="A4"><joint range="-2.0944 2.0944" armature="0.20" actuatorfrcrange="-176 176"/></default>
      <default class="A5"><joint range="-2.96706 2.96706" armature="0.10" damping="0.3" actuatorfrcrange="-110 110"/></default>
      <default class="A6"><joint range="-2.0944 2.0944" armature="0.05" damping="0.2" actuatorfrcrange="-40 40"/></default>
      <default class="A7"><joint range="-3.05433 3.05433" armature="0.05" damping="0.2" actuatorfrcrange="-40 40"/></default>
      <default class="finger">
        <joint type="slide" axis="0 1 0" range="0 0.04" armature="0.01" damping="10" actuatorgravcomp="false"/>
        <geom type="box" condim="4" friction="1.2 0.02 0.0002" solref="0.004 1" rgba="0.2 0.2 0.2 1" group="2"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="iiwa" gravcomp="1">
      <inertial mass="5.0" pos="-0.1 0 0.07" diaginertia="0.05 0.06 0.03"/>
      <geom name="base_col" type="cylinder" rgba="0.3 0.3 0.3 1" size="0.11 0.075" pos="0 0 0.075"/>

      <body name="link1" pos="0 0 0.1575" gravcomp="1">
        <inertial mass="5.76" pos="0 -0.03 0.12" diaginertia="0.0333 0.033 0.0123"/>
        <joint name="joint1" class="A1"/>
        <geom name="link1_col" type="capsule" size="0.09" fromto="0 0 0.04 0 -0.02 0.16"/>

        <body name="link2" pos="0 0 0.2025" quat="0 0 1 1" gravcomp="1">
          <inertial mass="6.35" pos="0.0003 0.059 0.042" quat="0 0 1 1" diaginertia="0.0305 0.0304 0.011"/>
          <joint name="joint2" class="A2"/>
          <geom name="link2_col" type="capsule" size="0.09" fromto="0 0 0 0 0.15 0.02"/>

          <body name="link3" pos="0 0.2045 0" quat="0 0 1 1" gravcomp="1">
            <inertial mass="3.5" pos="0 0.03 0.13" diaginertia="0.025 0.0238 0.0076"/>
            <joint name="joint3" class="A3"/>
            <geom name="link3_col" type="capsule" size="0.08" fromto="0 0 0.03 0 0.02 0.19"/>

            <body name="link4" pos="0 0 0.2155" quat="1 1 0 0" gravcomp="1">
              <inertial mass="3.5" pos="0 0.067 0.034" quat="1 1 0 0" diaginertia="0.017 0.0164 0.006"/>
              <joint name="joint4" class="A4"/>
              <geom name="link4_col" type="capsule" size="0.08" fromto="0 0 0 0 0.14 0.02"/>

              <body name="link5" pos="0 0.1845 0" quat="0 0 1 1" gravcomp="1">
                <inertial mass="3.5" pos="0.0001 0.021 0.076" diaginertia="0.01 0.0087 0.00449"/>
                <joint name="joint5" class="A5"/>
                <geom name="link5_col" type="capsule" size="0.075" fromto="0 0 0.03 0 0.02 0.17"/>

                <body name="link6" pos="0 0 0.2155" quat="1 1 0 0" gravcomp="1">
                  <inertial mass="1.8" pos="0 0.0006 0.0004" quat="1 1 0 0" diaginertia="0.0049 0.0047 0.0036"/>
                  <joint name="joint6" class="A6"/>
                  <geom name="link6_col" type="sphere" size="0.075" pos="0 0.01 0"/>

                  <body name="link7" pos="0 0.081 0" quat="0 0 1 1" gravcomp="1">
                    <inertial mass="1.2" pos="0 0 0.02" diaginertia="0.001 0.001 0.001"/>
                    <joint name="joint7" class="A7"/>
                    <geom name="link7_col" type="cylinder" size="0.06 0.0225" pos="0 0 0.0225" rgba="0.3 0.3 0.3 1"/>
                    <site name="flange" pos="0 0 0.045"/>

                    <!-- Parallel gripper: palm fixed to the flange, two fingers on slide joints
                         along the palm's +y / -y, 0 (closed) to 0.04 m each (80 mm stroke). -->
                    <body name="gripper" pos="0 0 0.045" gravcomp="1">
                      <inertial mass="0.8" pos="0 0 0.03" diaginertia="0.0012 0.0008 0.0008"/>
                      <geom name="palm_col" type="box" size="0.03 0.06 0.03" pos="0 0 0.03" rgba="0.2 0.2 0.2 1"/>
                      <site name="tcp" pos="0 0 0.105"/>

                      <body name="finger_left" pos="0 0 0.06" gravcomp="1">
                        <inertial mass="0.05" pos="0 0.008 0.045" diaginertia="2e-5 2e-5 5e-6"/>
                        <joint name="finger_left_joint" class="finger"/>
                        <geom name="finger_left_col" class="finger" size="0.012 0.008 0.045" pos="0 0.008 0.045"/>
                      </body>
                      <body name="finger_right" pos="0 0 0.06" gravcomp="1">
                        <inertial mass="0.05" pos="0 -0.008 0.045" diaginertia="2e-5 2e-5 5e-6"/>
                        <joint name="finger_right_joint" class="finger" axis="0 -1 0"/>
                        <geom name="finger_right_col" class="finger" size="0.012 0.008 0.045" pos="0 -0.008 0.045"/>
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

  <actuator>
    <!-- Drive torques, N*m, unbounded here: the total joint torque (ctrl + g(q)) is bounded by
         each joint's actuatorfrcrange = the iiwa 14 R820 torque limit of that axis. -->
    <motor name="joint1" joint="joint1"/>
    <motor name="joint2" joint="joint2"/>
    <motor name="joint3" joint="joint3"/>
    <motor name="joint4" joint="joint4"/>
    <motor name="joint5" joint="joint5"/>
    <motor name="joint6" joint="joint6"/>
    <motor name="joint7" joint="joint7"/>
    <!-- Finger position servos: ctrl is the finger opening (m), force bounded to 40 N. -->
    <position name="finger_left" joint="finger_left_joint" kp="1000" ctrlrange="0 0.04" forcerange="-40 40"/>
    <position name="finger_right" joint="finger_right_joint" kp="1000" ctrlrange="0 0.04" forcerange="-40 40"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0.785398 0 -1.5708 0 0 0 0.04 0.04" ctrl="0 0 0 0 0 0 0 0.04 0.04"/>
  </keyframe>
</mujoco>
