<!--
  terranav_jax skid-steer UGV on a height field.

  Placeholders {nrow} {ncol} {half_x} {half_y} {z_max} {base} {timestep} {iterations}
  {ls_iterations} are filled by terranav_jax.env.model.load_model.

  Contacts: only the four sphere wheels touch the terrain (sphere-vs-hfield is cheap in MJX;
  box-vs-hfield is ~13x slower). The chassis and the obstacles have no contacts: chassis
  strikes, bellying and obstacle collisions are detected geometrically by the env.
-->
<mujoco model="terranav_ugv">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast" cone="pyramidal"
          iterations="{iterations}" ls_iterations="{ls_iterations}">
    <flag eulerdamp="disable"/>
  </option>

  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6"/>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <hfield name="terrain" nrow="{nrow}" ncol="{ncol}" size="{half_x} {half_y} {z_max} {base}"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.5 0.4" rgb2="0.5 0.45 0.36"
             width="256" height="256"/>
    <material name="ground" texture="grid" texrepeat="40 40" rgba="1 1 1 1"/>
    <material name="body" rgba="0.85 0.55 0.1 1"/>
    <material name="tyre" rgba="0.1 0.1 0.1 1"/>
    <material name="pillar" rgba="0.55 0.75 0.3 1"/>
    <material name="box" rgba="0.2 0.7 0.7 1"/>
    <material name="goal" rgba="0.9 0.1 0.1 0.6"/>
  </asset>

  <default>
    <default class="wheel">
      <geom type="sphere" size="0.15" mass="2.0" material="tyre" contype="0" conaffinity="1"
            condim="3" friction="1.0 0.005 0.0001" solref="0.02 1" priority="1"/>
      <joint type="hinge" axis="0 1 0" damping="0.05" armature="0.01"/>
    </default>
    <default class="obstacle">
      <geom contype="0" conaffinity="0"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 30" dir="0.3 0.2 -1" directional="true" diffuse="0.7 0.7 0.7"/>
    <geom name="terrain" type="hfield" hfield="terrain" material="ground" contype="1" conaffinity="0"
          condim="3" friction="1.0 0.005 0.0001"/>
    <site name="goal" pos="0 0 -50" size="0.5" type="sphere" material="goal"/>

    <body name="chassis" pos="0 0 1">
      <freejoint name="root"/>
      <!-- 0.8 x 0.5 x 0.2 m chassis, 30 kg; no contacts (see header). -->
      <geom name="chassis" type="box" size="0.4 0.25 0.1" mass="30" material="body"
            contype="0" conaffinity="0"/>
      <!-- MuJoCo cameras look along their -z axis with +y up: this one looks along the body's +x. -->
      <camera name="depth" pos="0.42 0 0.1" xyaxes="0 -1 0 0 0 1" fovy="{fovy}"/>
      <site name="lidar" pos="0.3 0 0.15" size="0.02"/>
      <body name="wheel_fl" pos="0.28 0.32 -0.08"><joint name="fl" class="wheel"/><geom name="wheel_fl" class="wheel"/></body>
      <body name="wheel_rl" pos="-0.28 0.32 -0.08"><joint name="rl" class="wheel"/><geom name="wheel_rl" class="wheel"/></body>
      <body name="wheel_fr" pos="0.28 -0.32 -0.08"><joint name="fr" class="wheel"/><geom name="wheel_fr" class="wheel"/></body>
      <body name="wheel_rr" pos="-0.28 -0.32 -0.08"><joint name="rr" class="wheel"/><geom name="wheel_rr" class="wheel"/></body>
    </body>

{obstacle_geoms}
  </worldbody>

  <actuator>
    <velocity name="fl" joint="fl" kv="{kv}" ctrlrange="-12 12" forcerange="-{max_torque} {max_torque}"/>
    <velocity name="rl" joint="rl" kv="{kv}" ctrlrange="-12 12" forcerange="-{max_torque} {max_torque}"/>
    <velocity name="fr" joint="fr" kv="{kv}" ctrlrange="-12 12" forcerange="-{max_torque} {max_torque}"/>
    <velocity name="rr" joint="rr" kv="{kv}" ctrlrange="-12 12" forcerange="-{max_torque} {max_torque}"/>
  </actuator>
</mujoco>
