<!-- A planar rigid body: slide x, slide y, hinge z; the centre of mass lies on the hinge
     axis, so M_i is constant (diag(m, m, I_zz)) although the body rotates. -->
<mujoco model="planar_body">
  <worldbody>
    <body name="body" pos="0 0 0.2">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="theta" type="hinge" axis="0 0 1"/>
      <geom name="hull" type="box" size="0.6 0.3 0.15" mass="1" rgba="0.9 0.6 0.2 1"/>
      <geom name="nose" type="sphere" size="0.12" pos="0.6 0 0.15" mass="0" rgba="0.2 0.2 0.2 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x"/>
    <motor name="fy" joint="y"/>
    <motor name="tau" joint="theta"/>
  </actuator>
</mujoco>
