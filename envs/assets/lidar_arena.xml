<!--
  Differential-drive lidar robot (TurtleBot3 Waffle Pi sized) in a 4 x 4 m walled arena, for MJX.
  Read by envs/lidar_nav.py, which relies on the names below; see docs/lidar_nav.md.

  MJX constraints that shaped this file (../shared/device/README.md):
  - no cylinders (mjx.ray misses them, cylinder-box collisions are not implemented): boxes, capsules, spheres;
  - mjx.ray gathers m.mat_rgba, so at least one <material> must exist;
  - per-episode layouts come from mocap bodies (Data.mocap_pos / mocap_quat), never from a new model.
  Collision filter: the robot has contype 1 / conaffinity 0, every obstacle contype 0 / conaffinity 1, so the
  only collision pairs MJX builds are robot-vs-wall and robot-vs-obstacle (obstacles never collide with each
  other or with the walls). The env steps this model with contacts disabled and uses the pairs only to detect
  a collision (mjx.collision), so contact parameters (condim 1, solref) never act.
-->
<mujoco model="lidar_arena">
  <option timestep="0.125" integrator="implicitfast" gravity="0 0 0" iterations="4" ls_iterations="4"/>

  <asset>
    <material name="obstacle" rgba="0.45 0.45 0.5 1"/>
    <material name="wall" rgba="0.3 0.3 0.3 1"/>
    <material name="mover" rgba="0.85 0.35 0.2 1"/>
  </asset>

  <default>
    <geom condim="1" contype="0" conaffinity="1" material="obstacle"/>
  </default>

  <worldbody>
    <!-- walls: inner faces at x, y = +-2.0 m; 0.1 m thick, 0.4 m tall -->
    <geom name="wall_n" type="box" pos="0 2.05 0.2" size="2.1 0.05 0.2" material="wall"/>
    <geom name="wall_s" type="box" pos="0 -2.05 0.2" size="2.1 0.05 0.2" material="wall"/>
    <geom name="wall_e" type="box" pos="2.05 0 0.2" size="0.05 2.0 0.2" material="wall"/>
    <geom name="wall_w" type="box" pos="-2.05 0 0.2" size="0.05 2.0 0.2" material="wall"/>

    <!-- planar base: slide x, slide y, hinge yaw, each driven by a velocity actuator -->
    <body name="robot" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0.1" mass="1.8" diaginertia="0.03 0.03 0.03"/>
      <!-- collision shape: sphere whose equator (z = 0.2) circumscribes the 0.281 x 0.306 m footprint -->
      <geom name="robot_collision" type="sphere" size="0.21" pos="0 0 0.2" contype="1" conaffinity="0"
            group="3" rgba="0.2 0.6 0.9 0.3"/>
      <!-- visual footprint only (no collision) -->
      <geom name="robot_body" type="box" size="0.1405 0.153 0.07" pos="0 0 0.1" contype="0" conaffinity="0"
            group="2" rgba="0.2 0.6 0.9 1"/>
      <!-- LDS-01 stand-in: rays start here, at the collision sphere's centre, horizontal -->
      <site name="lidar" pos="0 0 0.2" size="0.02"/>
    </body>

    <!-- static obstacles: 3 boxes and 3 upright capsules, placed per episode through mocap_pos / mocap_quat -->
    <body name="obstacle_0" mocap="true" pos="10 10 0.2">
      <geom type="box" size="0.2 0.15 0.2"/>
    </body>
    <body name="obstacle_1" mocap="true" pos="11 10 0.2">
      <geom type="box" size="0.15 0.15 0.2"/>
    </body>
    <body name="obstacle_2" mocap="true" pos="12 10 0.2">
      <geom type="box" size="0.25 0.1 0.2"/>
    </body>
    <body name="obstacle_3" mocap="true" pos="13 10 0.2">
      <geom type="capsule" size="0.12 0.1"/>
    </body>
    <body name="obstacle_4" mocap="true" pos="14 10 0.2">
      <geom type="capsule" size="0.15 0.1"/>
    </body>
    <body name="obstacle_5" mocap="true" pos="15 10 0.2">
      <geom type="capsule" size="0.1 0.1"/>
    </body>

    <!-- moving obstacles (scenario "dynamic"): upright capsules on bounded back-and-forth segments -->
    <body name="mover_0" mocap="true" pos="10 12 0.2">
      <geom type="capsule" size="0.12 0.1" material="mover"/>
    </body>
    <body name="mover_1" mocap="true" pos="11 12 0.2">
      <geom type="capsule" size="0.12 0.1" material="mover"/>
    </body>
  </worldbody>

  <actuator>
    <!-- kv / mass = 200 / s: with implicitfast and 0.125 s substeps a commanded velocity is reached to 96 % in
         one substep from rest, so the base behaves as a velocity-commanded unicycle -->
    <velocity name="vx" joint="x" kv="360"/>
    <velocity name="vy" joint="y" kv="360"/>
    <velocity name="wz" joint="yaw" kv="6"/>
  </actuator>
</mujoco>
