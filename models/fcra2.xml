<mujoco model="fcra2">
  <!-- The fixed part of the arm's MJCF: compiler and solver choices, the default classes and
       the materials. fcra_sim.twin.model.to_xml fills every number of the classes and the
       options from ArmConfig and adds the bodies, cables, drives and the home keyframe;
       scene.xml holds what surrounds the arm (sky, light, camera). -->
  <compiler angle="degree" autolimits="true" />
  <option integrator="Euler" timestep="0.002" gravity="0 0 -9.81">
    <flag contact="disable" eulerdamp="disable" />
  </option>
  <default>
    <joint solreffriction="0.004 1" solimpfriction="0.99 0.999 0.001" solreflimit="0.004 1" solimplimit="0.99 0.999 0.001" />
    <geom contype="0" conaffinity="0" />
    <default class="hinge">
      <joint type="hinge" damping="0.05" range="-50 50" armature="0.001" />
    </default>
    <default class="slider">
      <joint type="slide" axis="-1 0 0" armature="19.7392" range="-0.035 0.035" />
      <geom type="box" material="slider" size="0.006 0.004 0.004" mass="0.05" />
    </default>
    <default class="link">
      <geom type="capsule" mass="0" material="tube" size="0.022" />
    </default>
    <default class="disc">
      <geom type="cylinder" euler="0 90 0" mass="0" material="frame" size="0.0416 0.003" />
    </default>
    <default class="guide">
      <site material="guide" size="0.002" />
    </default>
    <default class="cable">
      <tendon material="cable" damping="40" width="0.0005" />
    </default>
    <default class="drive">
      <general gear="3141.59" forcerange="-0.175 0.175" />
    </default>
  </default>
  <asset>
    <material name="tube" rgba="0.75 0.75 0.78 1" />
    <material name="frame" rgba="0.3 0.3 0.35 1" />
    <material name="slider" rgba="0.2 0.5 0.8 1" />
    <material name="payload" rgba="0.8 0.6 0.1 1" />
    <material name="guide" rgba="0.9 0.3 0.1 1" />
    <material name="marker" rgba="0.1 0.8 0.2 1" />
    <material name="cable" rgba="0.85 0.85 0.2 1" />
  </asset>
  <worldbody>
    <geom class="disc" name="base_disc" size="0.0416 0.004" pos="-0.012 0 0" />
    <geom name="base_frame" type="box" size="0.15 0.06 0.005" pos="-0.162 0 -0.048" material="frame" />
    <site class="guide" name="base_hole0" pos="-0.012 0.032 0" />
    <site class="guide" name="base_hole1" pos="-0.012 -0.016 0.0277128" />
    <site class="guide" name="base_hole2" pos="-0.012 -0.016 -0.0277128" />
    <site class="guide" name="base_hole3" pos="-0.012 0.016 0.0277128" />
    <site class="guide" name="base_hole4" pos="-0.012 -0.032 3.91887e-18" />
    <site class="guide" name="base_hole5" pos="-0.012 0.016 -0.0277128" />
    <body name="slider0" pos="-0.312 0.032 0">
      <joint class="slider" name="s0" />
      <geom class="slider" />
      <site class="guide" name="slider_site0" />
    </body>
    <body name="slider1" pos="-0.312 -0.016 0.0277128">
      <joint class="slider" name="s1" />
      <geom class="slider" />
      <site class="guide" name="slider_site1" />
    </body>
    <body name="slider2" pos="-0.312 -0.016 -0.0277128">
      <joint class="slider" name="s2" />
      <geom class="slider" />
      <site class="guide" name="slider_site2" />
    </body>
    <body name="slider3" pos="-0.312 0.016 0.0277128">
      <joint class="slider" name="s3" />
      <geom class="slider" />
      <site class="guide" name="slider_site3" />
    </body>
    <body name="slider4" pos="-0.312 -0.032 3.91887e-18">
      <joint class="slider" name="s4" />
      <geom class="slider" />
      <site class="guide" name="slider_site4" />
    </body>
    <body name="slider5" pos="-0.312 0.016 -0.0277128">
      <joint class="slider" name="s5" />
      <geom class="slider" />
      <site class="guide" name="slider_site5" />
    </body>
    <body name="seg0" pos="0 0 0">
      <joint class="hinge" name="j0a" axis="0 0 1" frictionloss="0.393021" />
      <joint class="hinge" name="j0b" axis="0 1 0" frictionloss="0.393021" />
      <inertial pos="0.0625 0 0" mass="0.3" diaginertia="0.0001452 0.000463225 0.000463225" />
      <geom class="link" name="link0" fromto="0.012 0 0 0.113 0 0" />
      <geom class="disc" pos="0.012 0 0" />
      <site class="guide" name="hole_p0_0" pos="0.012 0.032 0" />
      <site class="guide" name="hole_p0_1" pos="0.012 -0.016 0.0277128" />
      <site class="guide" name="hole_p0_2" pos="0.012 -0.016 -0.0277128" />
      <site class="guide" name="hole_p0_3" pos="0.012 0.016 0.0277128" />
      <site class="guide" name="hole_p0_4" pos="0.012 -0.032 3.91887e-18" />
      <site class="guide" name="hole_p0_5" pos="0.012 0.016 -0.0277128" />
      <geom class="disc" pos="0.113 0 0" />
      <site class="guide" name="hole_d0_3" pos="0.113 0.016 0.0277128" />
      <site class="guide" name="hole_d0_4" pos="0.113 -0.032 3.91887e-18" />
      <site class="guide" name="hole_d0_5" pos="0.113 0.016 -0.0277128" />
      <body name="seg1" pos="0.125 0 0">
        <joint class="hinge" name="j1a" axis="0 0 1" frictionloss="0.22151" />
        <joint class="hinge" name="j1b" axis="0 1 0" frictionloss="0.22151" />
        <inertial pos="0.0625 0 0" mass="0.3" diaginertia="0.0001452 0.000463225 0.000463225" />
        <geom class="link" name="link1" fromto="0.012 0 0 0.113 0 0" />
        <geom class="disc" pos="0.012 0 0" />
        <site class="guide" name="hole_p1_3" pos="0.012 0.016 0.0277128" />
        <site class="guide" name="hole_p1_4" pos="0.012 -0.032 3.91887e-18" />
        <site class="guide" name="hole_p1_5" pos="0.012 0.016 -0.0277128" />
        <geom class="link" name="tool" fromto="0.113 0 0 0.17 0 0" size="0.011" />
        <site name="ee" pos="0.17 0 0" material="marker" />
        <body name="payload" pos="0.17 0 0">
          <inertial pos="0 0 0" mass="0" diaginertia="0 0 0" />
          <geom type="sphere" size="0.03" mass="0" material="payload" />
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial class="cable" name="cable0" stiffness="77160.5" springlength="0 0.322444800">
      <site site="slider_site0" />
      <site site="base_hole0" />
      <site site="hole_p0_0" />
    </spatial>
    <spatial class="cable" name="cable1" stiffness="77160.5" springlength="0 0.322444800">
      <site site="slider_site1" />
      <site site="base_hole1" />
      <site site="hole_p0_1" />
    </spatial>
    <spatial class="cable" name="cable2" stiffness="77160.5" springlength="0 0.322444800">
      <site site="slider_site2" />
      <site site="base_hole2" />
      <site site="hole_p0_2" />
    </spatial>
    <spatial class="cable" name="cable3" stiffness="55679.3" springlength="0 0.446844800">
      <site site="slider_site3" />
      <site site="base_hole3" />
      <site site="hole_p0_3" />
      <site site="hole_d0_3" />
      <site site="hole_p1_3" />
    </spatial>
    <spatial class="cable" name="cable4" stiffness="55679.3" springlength="0 0.446844800">
      <site site="slider_site4" />
      <site site="base_hole4" />
      <site site="hole_p0_4" />
      <site site="hole_d0_4" />
      <site site="hole_p1_4" />
    </spatial>
    <spatial class="cable" name="cable5" stiffness="55679.3" springlength="0 0.446844800">
      <site site="slider_site5" />
      <site site="base_hole5" />
      <site site="hole_p0_5" />
      <site site="hole_d0_5" />
      <site site="hole_p1_5" />
    </spatial>
  </tendon>
  <actuator>
    <intvelocity class="drive" name="m0" joint="s0" kp="0.08" actrange="-109.956 109.956" />
    <velocity class="drive" name="v0" joint="s0" kv="0.00056" />
    <intvelocity class="drive" name="m1" joint="s1" kp="0.08" actrange="-109.956 109.956" />
    <velocity class="drive" name="v1" joint="s1" kv="0.00056" />
    <intvelocity class="drive" name="m2" joint="s2" kp="0.08" actrange="-109.956 109.956" />
    <velocity class="drive" name="v2" joint="s2" kv="0.00056" />
    <intvelocity class="drive" name="m3" joint="s3" kp="0.08" actrange="-109.956 109.956" />
    <velocity class="drive" name="v3" joint="s3" kv="0.00056" />
    <intvelocity class="drive" name="m4" joint="s4" kp="0.08" actrange="-109.956 109.956" />
    <velocity class="drive" name="v4" joint="s4" kv="0.00056" />
    <intvelocity class="drive" name="m5" joint="s5" kp="0.08" actrange="-109.956 109.956" />
    <velocity class="drive" name="v5" joint="s5" kv="0.00056" />
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 0 0 0 0 0 0 0 0" />
  </keyframe>
</mujoco>
