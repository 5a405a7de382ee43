<mujoco model="fcra3">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.55 0.65" rgb2="0.05 0.05 0.08" width="64" height="64"/>
  </asset>
  <default>
    <joint damping="0.05" range="-50 50" solreffriction="0.004 1" solimpfriction="0.99 0.999 0.001" solreflimit="0.004 1" solimplimit="0.99 0.999 0.001"/>
    <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.78 1"/>
    <site size="0.002" rgba="0.9 0.3 0.1 1"/>
  </default>
  <worldbody>
    <light pos="0.2 -0.6 0.8" dir="0 0.6 -0.8"/>
    <camera name="side" pos="0.21 -0.9 0.15" xyaxes="1 0 0 0 0.16 0.99"/>
    <geom name="base_disc" type="cylinder" size="0.0416 0.004" pos="-0.012 0 0" euler="0 90 0" rgba="0.3 0.3 0.35 1"/>
    <geom name="base_frame" type="box" size="0.15 0.06 0.005" pos="-0.162 0 -0.048" rgba="0.3 0.3 0.35 1"/>
    <site name="base_hole0" pos="-0.012 0.032 0"/>
    <site name="base_hole1" pos="-0.012 -0.016 0.0277128"/>
    <site name="base_hole2" pos="-0.012 -0.016 -0.0277128"/>
    <site name="base_hole3" pos="-0.012 0.0245134 0.0205692"/>
    <site name="base_hole4" pos="-0.012 -0.0300702 0.0109446"/>
    <site name="base_hole5" pos="-0.012 0.00555674 -0.0315138"/>
    <site name="base_hole6" pos="-0.012 0.00555674 0.0315138"/>
    <site name="base_hole7" pos="-0.012 -0.0300702 -0.0109446"/>
    <site name="base_hole8" pos="-0.012 0.0245134 -0.0205692"/>
    <body name="slider0" pos="-0.312 0.032 0">
      <joint name="s0" type="slide" axis="-1 0 0" armature="19.7392" damping="0" frictionloss="0" range="-0.035 0.035"/>
      <geom type="box" size="0.006 0.004 0.004" mass="0.05" rgba="0.2 0.5 0.8 1"/>
      <site name="slider_site0"/>
    </body>
    <body name="slider1" pos="-0.312 -0.016 0.0277128">
      <joint name="s1" type="slide" axis="-1 0 0" armature="19.7392" damping="0" frictionloss="0" range="-0.035 0.035"/>
      <geom type="box" size="0.006 0.004 0.004" mass="0.05" rgba="0.2 0.5 0.8 1"/>
      <site name="slider_site1"/>
    </body>
    <body name="slider2" pos="-0.312 -0.016 -0.0277128">
      <joint name="s2" type="slide" axis="-1 0 0" armature="19.7392" damping="0" frictionloss="0" range="-0.035 0.035"/>
      <geom type="box" size="0.006 0.004 0.004" mass="0.05" rgba="0.2 0.5 0.8 1"/>
      <site name="slider_site2"/>
    </body>
    <body name="slider3" pos="-0.312 0.0245134 0.0205692">
      <joint name="s3" type="slide" axis="-1 0 0" armature="19.7392" damping="0" frictionloss="0" range="-0.035 0.035"/>
      <geom type="box" size="0.006 0.004 0.004" mass="0.05" rgba="0.2 0.5 0.8 1"/>
      <site name="slider_site3"/>
    </body>
    <body name="slider4" pos="-0.312 -0.0300702 0.0109446">
      <joint name="s4" type="slide" axis="-1 0 0" armature="19.7392" damping="0" frictionloss="0" range="-0.035 0.035"/>
      <geom type="box" size="0.006 0.004 0.004" mass="0.05" rgba="0.2 0.5 0.8 1"/>
      <site name="slider_site4"/>
    </body>
    <body name="slider5" pos="-0.312 0.00555674 -0.0315138">
      <joint name="s5" type="slide" axis="-1 0 0" armature="19.7392" damping="0" frictionloss="0" range="-0.035 0.035"/>
      <geom type="box" size="0.006 0.004 0.004" mass="0.05" rgba="0.2 0.5 0.8 1"/>
      <site name="slider_site5"/>
    </body>
    <body name="slider6" pos="-0.312 0.00555674 0.0315138">
      <joint name="s6" type="slide" axis="-1 0 0" armature="19.7392" damping="0" frictionloss="0" range="-0.035 0.035"/>
      <geom type="box" size="0.006 0.004 0.004" mass="0.05" rgba="0.2 0.5 0.8 1"/>
      <site name="slider_site6"/>
    </body>
    <body name="slider7" pos="-0.312 -0.0300702 -0.0109446">
      <joint name="s7" type="slide" axis="-1 0 0" armature="19.7392" damping="0" frictionloss="0" range="-0.035 0.035"/>
      <geom type="box" size="0.006 0.004 0.004" mass="0.05" rgba="0.2 0.5 0.8 1"/>
      <site name="slider_site7"/>
    </body>
    <body name="slider8" pos="-0.312 0.0245134 -0.0205692">
      <joint name="s8" type="slide" axis="-1 0 0" armature="19.7392" damping="0" frictionloss="0" range="-0.035 0.035"/>
      <geom type="box" size="0.006 0.004 0.004" mass="0.05" rgba="0.2 0.5 0.8 1"/>
      <site name="slider_site8"/>
    </body>
    <body name="seg0" pos="0 0 0">
      <joint name="j0a" type="hinge" axis="0 0 1" frictionloss="0.564531" armature="0.001"/>
      <joint name="j0b" type="hinge" axis="0 1 0" frictionloss="0.564531" armature="0.001"/>
      <inertial pos="0.0625 0 0" mass="0.3" diaginertia="0.0001452 0.000463225 0.000463225"/>
      <geom name="link0" type="capsule" fromto="0.012 0 0 0.113 0 0" size="0.022" mass="0"/>
      <geom type="cylinder" size="0.0416 0.003" pos="0.012 0 0" euler="0 90 0" mass="0" rgba="0.3 0.3 0.35 1"/>
      <site name="hole_p0_0" pos="0.012 0.032 0"/>
      <site name="hole_p0_1" pos="0.012 -0.016 0.0277128"/>
      <site name="hole_p0_2" pos="0.012 -0.016 -0.0277128"/>
      <site name="hole_p0_3" pos="0.012 0.0245134 0.0205692"/>
      <site name="hole_p0_4" pos="0.012 -0.0300702 0.0109446"/>
      <site name="hole_p0_5" pos="0.012 0.00555674 -0.0315138"/>
      <site name="hole_p0_6" pos="0.012 0.00555674 0.0315138"/>
      <site name="hole_p0_7" pos="0.012 -0.0300702 -0.0109446"/>
      <site name="hole_p0_8" pos="0.012 0.0245134 -0.0205692"/>
      <geom type="cylinder" size="0.0416 0.003" pos="0.113 0 0" euler="0 90 0" mass="0" rgba="0.3 0.3 0.35 1"/>
      <site name="hole_d0_3" pos="0.113 0.0245134 0.0205692"/>
      <site name="hole_d0_4" pos="0.113 -0.0300702 0.0109446"/>
      <site name="hole_d0_5" pos="0.113 0.00555674 -0.0315138"/>
      <site name="hole_d0_6" pos="0.113 0.00555674 0.0315138"/>
      <site name="hole_d0_7" pos="0.113 -0.0300702 -0.0109446"/>
      <site name="hole_d0_8" pos="0.113 0.0245134 -0.0205692"/>
      <body name="seg1" pos="0.125 0 0">
        <joint name="j1a" type="hinge" axis="0 0 1" frictionloss="0.393021" armature="0.001"/>
        <joint name="j1b" type="hinge" axis="0 1 0" frictionloss="0.393021" armature="0.001"/>
        <inertial pos="0.0625 0 0" mass="0.3" diaginertia="0.0001452 0.000463225 0.000463225"/>
        <geom name="link1" type="capsule" fromto="0.012 0 0 0.113 0 0" size="0.022" mass="0"/>
        <geom type="cylinder" size="0.0416 0.003" pos="0.012 0 0" euler="0 90 0" mass="0" rgba="0.3 0.3 0.35 1"/>
        <site name="hole_p1_3" pos="0.012 0.0245134 0.0205692"/>
        <site name="hole_p1_4" pos="0.012 -0.0300702 0.0109446"/>
        <site name="hole_p1_5" pos="0.012 0.00555674 -0.0315138"/>
        <site name="hole_p1_6" pos="0.012 0.00555674 0.0315138"/>
        <site name="hole_p1_7" pos="0.012 -0.0300702 -0.0109446"/>
        <site name="hole_p1_8" pos="0.012 0.0245134 -0.0205692"/>
        <geom type="cylinder" size="0.0416 0.003" pos="0.113 0 0" euler="0 90 0" mass="0" rgba="0.3 0.3 0.35 1"/>
        <site name="hole_d1_6" pos="0.113 0.00555674 0.0315138"/>
        <site name="hole_d1_7" pos="0.113 -0.0300702 -0.0109446"/>
        <site name="hole_d1_8" pos="0.113 0.0245134 -0.0205692"/>
        <body name="seg2" pos="0.125 0 0">
          <joint name="j2a" type="hinge" axis="0 0 1" frictionloss="0.22151" armature="0.001"/>
          <joint name="j2b" type="hinge" axis="0 1 0" frictionloss="0.22151" armature="0.001"/>
          <inertial pos="0.0625 0 0" mass="0.3" diaginertia="0.0001452 0.000463225 0.000463225"/>
          <geom name="link2" type="capsule" fromto="0.012 0 0 0.113 0 0" size="0.022" mass="0"/>
          <geom type="cylinder" size="0.0416 0.003" pos="0.012 0 0" euler="0 90 0" mass="0" rgba="0.3 0.3 0.35 1"/>
          <site name="hole_p2_6" pos="0.012 0.00555674 0.0315138"/>
          <site name="hole_p2_7" pos="0.012 -0.0300702 -0.0109446"/>
          <site name="hole_p2_8" pos="0.012 0.0245134 -0.0205692"/>
          <geom name="tool" type="capsule" fromto="0.113 0 0 0.17 0 0" size="0.011" mass="0"/>
          <site name="ee" pos="0.17 0 0" size="0.005" rgba="0.1 0.8 0.2 1"/>
          <body name="payload" pos="0.17 0 0">
            <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>
            <geom type="sphere" size="0.015" mass="0" rgba="0.8 0.6 0.1 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <spatial name="cable0" stiffness="77160.5" springlength="0 0.322444800" damping="40" width="0.0005" rgba="0.85 0.85 0.2 1">
      <site site="slider_site0"/>
      <site site="base_hole0"/>
      <site site="hole_p0_0"/>
    </spatial>
    <spatial name="cable1" stiffness="77160.5" springlength="0 0.322444800" damping="40" width="0.0005" rgba="0.85 0.85 0.2 1">
      <site site="slider_site1"/>
      <site site="base_hole1"/>
      <site site="hole_p0_1"/>
    </spatial>
    <spatial name="cable2" stiffness="77160.5" springlength="0 0.322444800" damping="40" width="0.0005" rgba="0.85 0.85 0.2 1">
      <site site="slider_site2"/>
      <site site="base_hole2"/>
      <site site="hole_p0_2"/>
    </spatial>
    <spatial name="cable3" stiffness="55679.3" springlength="0 0.446844800" damping="40" width="0.0005" rgba="0.85 0.85 0.2 1">
      <site site="slider_site3"/>
      <site site="base_hole3"/>
      <site site="hole_p0_3"/>
      <site site="hole_d0_3"/>
      <site site="hole_p1_3"/>
    </spatial>
    <spatial name="cable4" stiffness="55679.3" springlength="0 0.446844800" damping="40" width="0.0005" rgba="0.85 0.85 0.2 1">
      <site site="slider_site4"/>
      <site site="base_hole4"/>
      <site site="hole_p0_4"/>
      <site site="hole_d0_4"/>
      <site site="hole_p1_4"/>
    </spatial>
    <spatial name="cable5" stiffness="55679.3" springlength="0 0.446844800" damping="40" width="0.0005" rgba="0.85 0.85 0.2 1">
      <site site="slider_site5"/>
      <site site="base_hole5"/>
      <site site="hole_p0_5"/>
      <site site="hole_d0_5"/>
      <site site="hole_p1_5"/>
    </spatial>
    <spatial name="cable6" stiffness="43554" springlength="0 0.571244800" damping="40" width="0.0005" rgba="0.85 0.85 0.2 1">
      <site site="slider_site6"/>
      <site site="base_hole6"/>
      <site site="hole_p0_6"/>
      <site site="hole_d0_6"/>
      <site site="hole_p1_6"/>
      <site site="hole_d1_6"/>
      <site site="hole_p2_6"/>
    </spatial>
    <spatial name="cable7" stiffness="43554" springlength="0 0.571244800" damping="40" width="0.0005" rgba="0.85 0.85 0.2 1">
      <site site="slider_site7"/>
      <site site="base_hole7"/>
      <site site="hole_p0_7"/>
      <site site="hole_d0_7"/>
      <site site="hole_p1_7"/>
      <site site="hole_d1_7"/>
      <site site="hole_p2_7"/>
    </spatial>
    <spatial name="cable8" stiffness="43554" springlength="0 0.571244800" damping="40" width="0.0005" rgba="0.85 0.85 0.2 1">
      <site site="slider_site8"/>
      <site site="base_hole8"/>
      <site site="hole_p0_8"/>
      <site site="hole_d0_8"/>
      <site site="hole_p1_8"/>
      <site site="hole_d1_8"/>
      <site site="hole_p2_8"/>
    </spatial>
  </tendon>
  <actuator>
    <intvelocity name="m0" joint="s0" gear="3141.59" kp="0.08" actrange="-109.956 109.956" forcerange="-0.175 0.175"/>
    <velocity name="v0" joint="s0" gear="3141.59" kv="0.00056" forcerange="-0.175 0.175"/>
    <intvelocity name="m1" joint="s1" gear="3141.59" kp="0.08" actrange="-109.956 109.956" forcerange="-0.175 0.175"/>
    <velocity name="v1" joint="s1" gear="3141.59" kv="0.00056" forcerange="-0.175 0.175"/>
    <intvelocity name="m2" joint="s2" gear="3141.59" kp="0.08" actrange="-109.956 109.956" forcerange="-0.175 0.175"/>
    <velocity name="v2" joint="s2" gear="3141.59" kv="0.00056" forcerange="-0.175 0.175"/>
    <intvelocity name="m3" joint="s3" gear="3141.59" kp="0.08" actrange="-109.956 109.956" forcerange="-0.175 0.175"/>
    <velocity name="v3" joint="s3" gear="3141.59" kv="0.00056" forcerange="-0.175 0.175"/>
    <intvelocity name="m4" joint="s4" gear="3141.59" kp="0.08" actrange="-109.956 109.956" forcerange="-0.175 0.175"/>
    <velocity name="v4" joint="s4" gear="3141.59" kv="0.00056" forcerange="-0.175 0.175"/>
    <intvelocity name="m5" joint="s5" gear="3141.59" kp="0.08" actrange="-109.956 109.956" forcerange="-0.175 0.175"/>
    <velocity name="v5" joint="s5" gear="3141.59" kv="0.00056" forcerange="-0.175 0.175"/>
    <intvelocity name="m6" joint="s6" gear="3141.59" kp="0.08" actrange="-109.956 109.956" forcerange="-0.175 0.175"/>
    <velocity name="v6" joint="s6" gear="3141.59" kv="0.00056" forcerange="-0.175 0.175"/>
    <intvelocity name="m7" joint="s7" gear="3141.59" kp="0.08" actrange="-109.956 109.956" forcerange="-0.175 0.175"/>
    <velocity name="v7" joint="s7" gear="3141.59" kv="0.00056" forcerange="-0.175 0.175"/>
    <intvelocity name="m8" joint="s8" gear="3141.59" kp="0.08" actrange="-109.956 109.956" forcerange="-0.175 0.175"/>
    <velocity name="v8" joint="s8" gear="3141.59" kv="0.00056" forcerange="-0.175 0.175"/>
  </actuator>
</mujoco>
