<!-- A 1-DOF slider: the two mechanical systems of the report's fig. 2.1/2.2 example
     (Rodriguez-Angeles & Nijmeijer mutual synchronization, section 2.3):
     M q'' + C q' = tau with M = 5 kg and C = 3 N s/m, the C modelled as joint damping.
     q = x from one slide joint; one motor (gear 1), so tau = ctrl. -->
<mujoco model="slider_1dof">
  <worldbody>
    <body name="body" pos="0 0 0.25">
      <joint name="x" type="slide" axis="1 0 0" damping="3"/>
      <geom name="block" type="box" size="0.25 0.25 0.25" mass="5" rgba="0.9 0.55 0.2 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="1"/>
  </actuator>
</mujoco>
