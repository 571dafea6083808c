<!--
  compliant-dmp validation task (thesis 5.8, 1.2.2): unscrewing a burndy connector next to a
  mock beam pipe and a collimator-like housing.

  The scene includes scene.xml whole (robot, table, block, obstacle slots, cameras), so the arm
  joints stay first in the model and IiwaSim / the driver work on it unchanged. It adds:

  - "beam_pipe": a stainless pipe (radius 0.08 m) along the world y axis at x = 0.90 m, axis
    height 0.20 m, on two stands; static, it does not move with the connector.
  - "burndy": the device mount (static). Its frame is the connector frame: origin at the plug's
    centre when seated, local x = the connector axis = the pull direction (out of the socket),
    local z = up. It carries the collimator-like housing (a box the pipe runs through, with a
    pedestal down to the table), the socket collar on the housing's front face, and
  - "connector": the plug (brass cylinder, 35 mm diameter, 70 mm long, 0.15 kg), on two joints
    along the same axis: "connector_turn" (hinge, 0 to 90 deg, positive = unscrewing,
    counter-clockwise seen from the robot) and "connector_pull" (slide, 0 to 0.10 m out of the
    socket). Dry friction (frictionloss) and damping: turning needs 0.8 N*m to break away
    (+0.2 N*m*s/rad), pulling 5 N (+10 N*s/m).

  Interlock (rotate then pull): the joint equality "connector_lock" (active by default) holds
  the slide at 0; drivers/mujoco/burndy.py (BurndyTask.step_hook, run after every physics step
  by BurndySim) releases it once the hinge is within 5 deg of its 90 deg end stop, and, while
  the plug is out of its seat, holds the hinge where it is with "connector_hold". Without the
  hook the plug stays locked in its socket (fail-safe).

  The values below are the nominal pose: connector centre (0.60, -0.18, 0.22), axis along
  world -x (towards the robot's base side, yaw = pi). BurndyTask.load_scene moves the mount and
  resizes the pedestal for other poses; keep the two in step when editing (the housing layout
  constants live in burndy.py). Collision bits as scene.xml: housing, collar and plug are
  environment geoms (contype 2, conaffinity 1): they touch the robot and free objects only.
-->
<mujoco model="burndy_scene">
  <include file="scene.xml"/>

  <default>
    <default class="burndy_visual">
      <geom contype="0" conaffinity="0" group="1" mass="0"/>
    </default>
    <default class="plug">
      <geom contype="2" conaffinity="1" condim="4" friction="1.0 0.02 0.0002" solref="0.004 1"/>
    </default>
  </default>

  <asset>
    <material name="steel" rgba="0.72 0.74 0.78 1" specular="0.6" shininess="0.6" reflectance="0.1"/>
    <material name="housing" rgba="0.32 0.42 0.55 1" specular="0.3"/>
    <material name="collar" rgba="0.25 0.25 0.27 1" specular="0.4"/>
    <material name="brass" rgba="0.86 0.74 0.32 1" specular="0.7" shininess="0.8"/>
  </asset>

  <worldbody>
    <!-- Mock beam pipe with flanges, on two stands (static, x = 0.90, axis z = 0.20). The right
         stand is clear of the housing for connector poses down to y = -0.23. -->
    <body name="beam_pipe" pos="0.90 0 0.20">
      <geom name="beam_pipe" class="env" type="cylinder" size="0.08 0.65" quat="0.7071068 0.7071068 0 0" material="steel"/>
      <geom class="burndy_visual" type="cylinder" size="0.105 0.012" pos="0 0.60 0" quat="0.7071068 0.7071068 0 0" material="steel"/>
      <geom class="burndy_visual" type="cylinder" size="0.105 0.012" pos="0 -0.60 0" quat="0.7071068 0.7071068 0 0" material="steel"/>
      <geom class="burndy_visual" type="cylinder" size="0.105 0.012" pos="0 0.10 0" quat="0.7071068 0.7071068 0 0" material="steel"/>
      <geom name="pipe_stand_left" class="env" type="box" size="0.05 0.03 0.06" pos="0 0.45 -0.14" material="collar"/>
      <geom name="pipe_stand_right" class="env" type="box" size="0.05 0.03 0.06" pos="0 -0.545 -0.14" material="collar"/>
      <geom class="burndy_visual" type="box" size="0.09 0.07 0.005" pos="0 0.45 -0.195" material="collar"/>
      <geom class="burndy_visual" type="box" size="0.09 0.05 0.005" pos="0 -0.545 -0.195" material="collar"/>
    </body>

    <!-- The device: mount frame = connector frame (x = pull direction, z up). -->
    <body name="burndy" pos="0.60 -0.18 0.22" quat="0 0 0 1">
      <geom name="burndy_housing" class="env" type="box" size="0.16 0.15 0.13" pos="-0.245 0.11 -0.03" material="housing"/>
      <geom name="burndy_pedestal" class="env" type="box" size="0.12 0.11 0.03" pos="-0.245 0.11 -0.19" material="collar"/>
      <geom name="burndy_collar" class="env" type="cylinder" size="0.03 0.025" pos="-0.06 0 0" quat="0.7071068 0 0.7071068 0" material="collar"/>
      <geom class="burndy_visual" type="cylinder" size="0.048 0.004" pos="-0.081 0 0" quat="0.7071068 0 0.7071068 0" material="collar"/>
      <!-- End-stop marks on the collar face: red = locked (0 deg), green = unlocked (90 deg). -->
      <geom class="burndy_visual" type="box" size="0.001 0.003 0.006" pos="-0.0345 0 0.024" rgba="0.85 0.1 0.1 1"/>
      <geom class="burndy_visual" type="box" size="0.001 0.006 0.003" pos="-0.0345 -0.024 0" rgba="0.1 0.75 0.2 1"/>
      <site name="burndy_socket" pos="0 0 0" size="0.005" group="4"/>

      <body name="connector">
        <inertial mass="0.15" pos="0 0 0" diaginertia="2.3e-5 7.3e-5 7.3e-5"/>
        <!-- solimpfriction near 1: dry friction with almost no creep below the breakaway load. -->
        <joint name="connector_pull" type="slide" axis="1 0 0" range="0 0.10" damping="10" frictionloss="5"
               armature="0.02" solimpfriction="0.9999 0.9999 0.001" solreflimit="0.004 1"/>
        <joint name="connector_turn" type="hinge" axis="1 0 0" range="0 1.5707963" damping="0.2" frictionloss="0.8"
               armature="0.002" solimpfriction="0.9999 0.9999 0.001" solreflimit="0.004 1"/>
        <geom name="connector" class="plug" type="cylinder" size="0.0175 0.035" quat="0.7071068 0 0.7071068 0" material="brass"/>
        <!-- Knurled nut, cable stub, bayonet pin and a stripe to show the turn (visual). -->
        <geom class="burndy_visual" type="cylinder" size="0.0195 0.007" pos="0.026 0 0" quat="0.7071068 0 0.7071068 0" material="collar"/>
        <geom class="burndy_visual" type="cylinder" size="0.008 0.02" pos="0.055 0 0" quat="0.7071068 0 0.7071068 0" rgba="0.1 0.1 0.1 1"/>
        <geom class="burndy_visual" type="capsule" size="0.003" fromto="-0.03 0 0.015 -0.03 0 0.025" material="steel"/>
        <geom class="burndy_visual" type="box" size="0.016 0.003 0.001" pos="-0.004 0 0.0172" rgba="0.95 0.95 0.95 1"/>
        <site name="connector_grip" pos="0 0 0" size="0.005" group="4"/>
      </body>
    </body>

    <!-- Cameras on the task (they track the device when its pose changes): an overview from
         the -y side, and a close-up along the connector axis from the robot's side. -->
    <camera name="burndy" pos="0.25 -0.75 0.60" mode="targetbody" target="burndy"/>
    <camera name="burndy_axis" pos="0.22 -0.30 0.42" mode="targetbody" target="burndy"/>
  </worldbody>

  <equality>
    <!-- Stiffer than the default (0.02 s) weld: the light plug would otherwise slip ~1 deg
         against the grasp under the turning friction. -->
    <weld name="grasp_connector" body1="gripper" body2="connector" active="false" solref="0.004 1"/>
    <!-- The interlock (see drivers/mujoco/burndy.py): slide held at 0 until turned. -->
    <joint name="connector_lock" joint1="connector_pull" polycoef="0 0 0 0 0" active="true" solref="0.004 1"/>
    <joint name="connector_hold" joint1="connector_turn" polycoef="1.5707963 0 0 0 0" active="false" solref="0.004 1"/>
  </equality>
</mujoco>
