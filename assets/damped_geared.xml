<!-- A test agent with joint damping, armature and actuator gears other than one, used to check
     that passive forces and the gear map are accounted for: T = gear * ctrl. -->
<mujoco model="damped_geared">
  <worldbody>
    <body name="body" pos="0 0 0.3">
      <joint name="x" type="slide" axis="1 0 0" damping="3" armature="0.5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="1.5" stiffness="2"/>
      <geom name="shell" type="sphere" size="0.3" mass="1" rgba="0.3 0.8 0.4 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fy" joint="y" gear="-2.5"/>
    <motor name="fx" joint="x" gear="4"/>
  </actuator>
</mujoco>
