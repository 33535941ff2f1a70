<!-- What a controller might believe about planar_body_offset.xml: the centre of mass at 0.3 m
     instead of 0.4 m, 20 % less rotational inertia, and no joint damping modelled (the plant has
     none either; see scenarios/planar_wrong_model.toml, whose agent adds damping). -->
<mujoco model="planar_body_offset_estimate">
  <worldbody>
    <body name="body" pos="0 0 0.2">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="theta" type="hinge" axis="0 0 1"/>
      <inertial pos="0.3 0 0" mass="1" diaginertia="0.016 0.032 0.04"/>
      <geom name="hull" type="box" size="0.6 0.3 0.15" pos="0.3 0 0" mass="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x"/>
    <motor name="fy" joint="y"/>
    <motor name="tau" joint="theta"/>
  </actuator>
</mujoco>
