<!-- The planar body with its centre of mass 0.4 m off the hinge axis: M_i depends on theta
     and C_i(q, qdot) qdot is non-zero (the centripetal force of the offset mass). -->
<mujoco model="planar_body_offset">
  <worldbody>
    <body name="body" pos="0 0 0.2">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="theta" type="hinge" axis="0 0 1"/>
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
