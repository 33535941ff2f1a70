<!-- planar_body_offset.xml with viscous damping on every joint (the plant of
     scenarios/planar_wrong_model.toml, whose controller believes there is none). -->
<mujoco model="planar_body_offset_damped">
  <worldbody>
    <body name="body" pos="0 0 0.2">
      <joint name="x" type="slide" axis="1 0 0" damping="2"/>
      <joint name="y" type="slide" axis="0 1 0" damping="2"/>
      <joint name="theta" type="hinge" axis="0 0 1" damping="0.2"/>
      <inertial pos="0.4 0 0" mass="1" diaginertia="0.02 0.04 0.05"/>
      <geom name="hull" type="box" size="0.6 0.3 0.15" pos="0.3 0 0" mass="0" rgba="0.9 0.4 0.3 1"/>
      <geom name="com" type="sphere" size="0.1" pos="0.4 0 0.16" mass="0" rgba="0.1 0.1 0.1 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x"/>
    <motor name="fy" joint="y"/>
    <motor name="tau" joint="theta"/>
  </actuator>
</mujoco>
