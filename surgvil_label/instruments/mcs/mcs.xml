<!-- da Vinci Monopolar Curved Scissors 400179, from primitive geoms (see README.md).
     Same frames as the needle driver (DESIGN.md): shaft, pitch link (9.1 mm), tool frame
     on the yaw axis with z the jaw bisector and y the yaw axis. The blades are straight
     for 7 mm, then curve towards -y_tool to the tip at (0, -1.6 mm, 15.5 mm). -->
<mujoco model="mcs">
  <compiler angle="degree" autolimits="true"/>
  <option gravity="0 0 0"/>

  <default>
    <geom contype="0" conaffinity="0" group="1"/>
    <joint limited="true" damping="0"/>
    <site group="4" size="0.0005"/>
  </default>

  <asset>
    <material name="mcs_shaft" rgba="0.09 0.09 0.10 1" specular="0.4" shininess="0.5"/>
    <material name="mcs_metal" rgba="0.74 0.74 0.76 1" specular="0.9" shininess="0.8"/>
    <material name="mcs_blade" rgba="0.80 0.80 0.82 1" specular="1.0" shininess="0.9"/>
  </asset>

  <worldbody>
    <body name="shaft" pos="0 0 0.1">
      <freejoint name="base"/>
      <geom name="shaft_tube" type="cylinder" size="0.00415" fromto="0 0 -0.35 0 0 -0.0065" material="mcs_shaft"/>
      <geom name="clevis" type="cylinder" size="0.0035" fromto="0 0 -0.0065 0 0 -0.0015" material="mcs_metal"/>
      <geom name="clevis_prong_pos" type="box" size="0.0007 0.0025 0.0018" pos="0.0028 0 0" material="mcs_metal"/>
      <geom name="clevis_prong_neg" type="box" size="0.0007 0.0025 0.0018" pos="-0.0028 0 0" material="mcs_metal"/>
      <geom name="pitch_pin" type="cylinder" size="0.0012" fromto="-0.0035 0 0 0.0035 0 0" material="mcs_metal"/>

      <body name="pitch_link">
        <joint name="pitch" type="hinge" axis="1 0 0" range="-80 80"/>
        <geom name="wrist_link" type="box" size="0.002 0.0026 0.004" pos="0 0 0.0045" material="mcs_metal"/>
        <geom name="yaw_pin" type="cylinder" size="0.001" fromto="0 -0.003 0.0091 0 0.003 0.0091" material="mcs_metal"/>

        <body name="tool" pos="0 0 0.0091">
          <joint name="yaw" type="hinge" axis="0 1 0" range="-80 80"/>
          <inertial pos="0 0 0" mass="0.001" diaginertia="1e-9 1e-9 1e-9"/>
          <site name="tool" pos="0 0 0"/>
          <site name="tip" pos="0 -0.0016 0.0155"/>

          <body name="blade1">
            <joint name="blade1" type="hinge" axis="0 1 0" range="0 40"/>
            <geom name="blade1_root" type="box" size="0.0004 0.001" fromto="0.0004 0 0 0.0004 0 0.007" material="mcs_blade"/>
            <geom name="blade1_curve" type="box" size="0.0004 0.0008" fromto="0.0004 0 0.007 0.0004 -0.0016 0.0155" material="mcs_blade"/>
            <site name="blade1_tip" pos="0.0004 -0.00154 0.01516"/>
          </body>
          <body name="blade2">
            <joint name="blade2" type="hinge" axis="0 1 0" range="-40 0"/>
            <geom name="blade2_root" type="box" size="0.0004 0.001" fromto="-0.0004 0 0 -0.0004 0 0.007" material="mcs_blade"/>
            <geom name="blade2_curve" type="box" size="0.0004 0.0008" fromto="-0.0004 0 0.007 -0.0004 -0.0016 0.0155" material="mcs_blade"/>
            <site name="blade2_tip" pos="-0.0004 -0.00154 0.01516"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
