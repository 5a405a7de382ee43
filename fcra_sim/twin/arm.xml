<mujoco model="fcra">
  <!-- The fixed part of the arm's MJCF: compiler and solver choices, the default classes and
       the materials. fcra_sim.twin.model.to_xml fills every number of the classes and the
       options from ArmConfig and adds the bodies, cables, drives and the home keyframe;
       scene.xml holds what surrounds the arm (sky, light, camera). -->
  <compiler angle="degree" autolimits="true"/>
  <option>
    <flag contact="disable" eulerdamp="disable"/>
  </option>
  <default>
    <joint/>
    <geom contype="0" conaffinity="0"/>
    <default class="hinge">
      <joint type="hinge"/>
    </default>
    <default class="slider">
      <joint type="slide" axis="-1 0 0"/>
      <geom type="box" material="slider"/>
    </default>
    <default class="link">
      <geom type="capsule" mass="0" material="tube"/>
    </default>
    <default class="disc">
      <geom type="cylinder" euler="0 90 0" mass="0" material="frame"/>
    </default>
    <default class="guide">
      <site material="guide"/>
    </default>
    <default class="cable">
      <tendon material="cable"/>
    </default>
    <default class="drive">
      <general/>
    </default>
  </default>
  <asset>
    <material name="tube" rgba="0.75 0.75 0.78 1"/>
    <material name="frame" rgba="0.3 0.3 0.35 1"/>
    <material name="slider" rgba="0.2 0.5 0.8 1"/>
    <material name="payload" rgba="0.8 0.6 0.1 1"/>
    <material name="guide" rgba="0.9 0.3 0.1 1"/>
    <material name="marker" rgba="0.1 0.8 0.2 1"/>
    <material name="cable" rgba="0.85 0.85 0.2 1"/>
  </asset>
</mujoco>
