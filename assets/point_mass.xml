<!-- A planar point mass: the agent of the seed report's chapter 6.
     q = (x, y) from two slide joints; one motor per DOF (gear 1), so T_i = ctrl.
     Total mass 1 kg; scenarios set per-agent masses with agents.masses. -->
<mujoco model="point_mass">
  <worldbody>
    <body name="body" pos="0 0 0.5">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <geom name="shell" type="sphere" size="0.5" mass="1" rgba="0.2 0.5 0.9 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="1"/>
    <motor name="fy" joint="y" gear="1"/>
  </actuator>
</mujoco>
