<!-- A 3-DOF point mass in free space: the spacecraft case of Lee & Li.
     q = (x, y, z) from three slide joints; one motor per DOF. Run it with zero gravity
     (the scenario's sim.gravity); gravity along z would be a constant bias the controllers cancel. -->
<mujoco model="point_mass_3d">
  <worldbody>
    <body name="body" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <geom name="hull" type="box" size="0.4 0.3 0.2" mass="1" rgba="0.8 0.8 0.85 1"/>
      <geom name="panel_l" type="box" size="0.05 0.6 0.02" pos="-0.45 0 0" mass="0.0" rgba="0.2 0.3 0.8 1"/>
      <geom name="panel_r" type="box" size="0.05 0.6 0.02" pos="0.45 0 0" mass="0.0" rgba="0.2 0.3 0.8 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x"/>
    <motor name="fy" joint="y"/>
    <motor name="fz" joint="z"/>
  </actuator>
</mujoco>
