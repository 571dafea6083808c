<!--
  compliant-dmp simulation scene: the iiwa 14 (iiwa14.xml) on a work table, lights, cameras,
  a graspable block, and a pool of obstacle slots for run-time obstacles.

  Obstacles: mocap bodies "obstacle_box_<i>" and "obstacle_cylinder_<i>" (one geom each), parked
  out of reach at z = -10 m and invisible. drivers/mujoco/sim.py turns a free slot into a named
  obstacle by resizing its geom (size, aabb, rbound, bvh), making it visible and moving the mocap
  body; removing it parks the slot again. Adding, moving and removing obstacles therefore needs
  no recompilation and keeps the simulation state (8 boxes + 8 cylinders here; add slots by
  copying a body). Collision bits (see iiwa14.xml): environment contype=2 conaffinity=1 (touches the
  robot and free objects, not the table), free objects 3/3.
-->
<mujoco model="iiwa14_scene">
  <include file="iiwa14.xml"/>

  <statistic center="0.4 0 0.4" extent="1.2"/>
  <visual>
    <global offwidth="1280" offheight="960" azimuth="150" elevation="-25"/>
    <headlight diffuse="0.5 0.5 0.5" ambient="0.3 0.3 0.3" specular="0 0 0"/>
  </visual>

  <default>
    <default class="env">
      <geom contype="2" conaffinity="1" condim="3" friction="0.8 0.005 0.0001"/>
    </default>
    <default class="obstacle">
      <geom contype="2" conaffinity="1" condim="3" rgba="0.8 0.15 0.15 0" friction="0.8 0.005 0.0001"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512" rgb1="0.3 0.32 0.35" rgb2="0.22 0.24 0.26"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <material name="wood" rgba="0.62 0.5 0.36 1"/>
  </asset>

  <worldbody>
    <light name="top" pos="0.4 0 2.5" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" class="env" type="plane" size="3 3 0.05" pos="0 0 -0.75" material="grid"/>

    <!-- Work table: top surface at z = 0, the robot base stands on it at the origin. -->
    <body name="table" pos="0.375 0 0">
      <geom name="table_top" class="env" type="box" size="0.625 0.7 0.025" pos="0 0 -0.025" material="wood"/>
      <geom class="env" contype="0" conaffinity="0" type="box" size="0.03 0.03 0.36" pos="0.55 0.62 -0.41" material="wood"/>
      <geom class="env" contype="0" conaffinity="0" type="box" size="0.03 0.03 0.36" pos="0.55 -0.62 -0.41" material="wood"/>
      <geom class="env" contype="0" conaffinity="0" type="box" size="0.03 0.03 0.36" pos="-0.55 0.62 -0.41" material="wood"/>
      <geom class="env" contype="0" conaffinity="0" type="box" size="0.03 0.03 0.36" pos="-0.55 -0.62 -0.41" material="wood"/>
    </body>

    <!-- A graspable block (free body), 50 mm cube, 0.2 kg, on the table. -->
    <body name="block" pos="0.55 0.35 0.025">
      <freejoint name="block"/>
      <geom name="block" type="box" size="0.025 0.025 0.025" mass="0.2" contype="3" conaffinity="3"
            condim="4" friction="1.0 0.02 0.0002" rgba="0.15 0.45 0.85 1"/>
    </body>

    <camera name="front" pos="1.9 0 0.75" xyaxes="0 1 0 -0.3 0 0.954"/>
    <camera name="side" pos="0.45 -1.8 0.7" xyaxes="1 0 0 0 0.3 0.954"/>
    <camera name="top" pos="0.45 0 2.2" xyaxes="0 -1 0 1 0 0"/>

    <body name="obstacle_box_0" mocap="true" pos="0.0 2 -10">
      <geom name="obstacle_box_0" class="obstacle" type="box" size="0.05 0.05 0.05"/>
    </body>
    <body name="obstacle_box_1" mocap="true" pos="0.5 2 -10">
      <geom name="obstacle_box_1" class="obstacle" type="box" size="0.05 0.05 0.05"/>
    </body>
    <body name="obstacle_box_2" mocap="true" pos="1.0 2 -10">
      <geom name="obstacle_box_2" class="obstacle" type="box" size="0.05 0.05 0.05"/>
    </body>
    <body name="obstacle_box_3" mocap="true" pos="1.5 2 -10">
      <geom name="obstacle_box_3" class="obstacle" type="box" size="0.05 0.05 0.05"/>
    </body>
    <body name="obstacle_box_4" mocap="true" pos="2.0 2 -10">
      <geom name="obstacle_box_4" class="obstacle" type="box" size="0.05 0.05 0.05"/>
    </body>
    <body name="obstacle_box_5" mocap="true" pos="2.5 2 -10">
      <geom name="obstacle_box_5" class="obstacle" type="box" size="0.05 0.05 0.05"/>
    </body>
    <body name="obstacle_box_6" mocap="true" pos="3.0 2 -10">
      <geom name="obstacle_box_6" class="obstacle" type="box" size="0.05 0.05 0.05"/>
    </body>
    <body name="obstacle_box_7" mocap="true" pos="3.5 2 -10">
      <geom name="obstacle_box_7" class="obstacle" type="box" size="0.05 0.05 0.05"/>
    </body>
    <body name="obstacle_cylinder_0" mocap="true" pos="0.0 -2 -10">
      <geom name="obstacle_cylinder_0" class="obstacle" type="cylinder" size="0.05 0.05"/>
    </body>
    <body name="obstacle_cylinder_1" mocap="true" pos="0.5 -2 -10">
      <geom name="obstacle_cylinder_1" class="obstacle" type="cylinder" size="0.05 0.05"/>
    </body>
    <body name="obstacle_cylinder_2" mocap="true" pos="1.0 -2 -10">
      <geom name="obstacle_cylinder_2" class="obstacle" type="cylinder" size="0.05 0.05"/>
    </body>
    <body name="obstacle_cylinder_3" mocap="true" pos="1.5 -2 -10">
      <geom name="obstacle_cylinder_3" class="obstacle" type="cylinder" size="0.05 0.05"/>
    </body>
    <body name="obstacle_cylinder_4" mocap="true" pos="2.0 -2 -10">
      <geom name="obstacle_cylinder_4" class="obstacle" type="cylinder" size="0.05 0.05"/>
    </body>
    <body name="obstacle_cylinder_5" mocap="true" pos="2.5 -2 -10">
      <geom name="obstacle_cylinder_5" class="obstacle" type="cylinder" size="0.05 0.05"/>
    </body>
    <body name="obstacle_cylinder_6" mocap="true" pos="3.0 -2 -10">
      <geom name="obstacle_cylinder_6" class="obstacle" type="cylinder" size="0.05 0.05"/>
    </body>
    <body name="obstacle_cylinder_7" mocap="true" pos="3.5 -2 -10">
      <geom name="obstacle_cylinder_7" class="obstacle" type="cylinder" size="0.05 0.05"/>
    </body>
  </worldbody>

  <equality>
    <!-- Weld-style grasp of the block by the gripper; IiwaSim.grasp() sets the relative pose
         and activates it, IiwaSim.release() deactivates it. -->
    <weld name="grasp_block" body1="gripper" body2="block" active="false"/>
  </equality>
</mujoco>
