<!-- A differential-drive (unicycle) robot for the Lawton et al. (2.8) baseline.
     q = (x, y, z, yaw, left, right): the chassis frame's origin is the centre of the wheel axle
     (x, y, z in the world, yaw about world z; roll and pitch are fixed by construction, so
     nq = nv = 6 and there is no free joint), then the two driven wheel hinges. Wheel radius
     r = 0.1 m, axle half-width b = 0.2 m (left wheel at +y). Two motors (gear 1: ctrl = wheel
     torque, N·m) on the wheels, nothing on the chassis: the robot is under-actuated and moves
     only through wheel-floor friction (the scenario must enable the floor: sim.floor = true,
     sim.contacts = true). A frictionless skid sphere (condim 1, priority 1 so that its condim wins over the floor's) at the back carries part of the
     weight. Each wheel collides as a sphere of the wheel's radius (one contact point under the
     axle, as a rounded tyre; invisible, group 3) and is drawn as a cylinder (no collision): a flat
     cylinder touches the floor in two points 4 cm apart, whose scrubbing friction resists yaw far
     more than a real tyre. Mass 4 + 2 x 0.5 + 0.1 kg. -->
<mujoco model="diff_drive">
  <worldbody>
    <body name="chassis" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <geom name="hull" type="box" size="0.22 0.15 0.04" pos="-0.08 0 0.03" mass="4" rgba="0.2 0.5 0.8 1"/>
      <geom name="nose" type="sphere" size="0.03" pos="0.16 0 0.08" mass="0" contype="0" conaffinity="0"
            rgba="0.9 0.9 0.2 1"/>
      <geom name="skid" type="sphere" size="0.03" pos="-0.25 0 -0.07" mass="0.1" condim="1" priority="1"
            rgba="0.3 0.3 0.3 1"/>
      <body name="left_wheel" pos="0 0.2 0">
        <joint name="left" type="hinge" axis="0 1 0"/>
        <geom name="left_tyre" type="sphere" size="0.1" mass="0.5" friction="1.2 0.005 0.0001"
              group="3" rgba="0.1 0.1 0.1 0"/>
        <geom name="left_rim" type="cylinder" size="0.1 0.02" zaxis="0 1 0" mass="0" contype="0" conaffinity="0"
              rgba="0.1 0.1 0.1 1"/>
      </body>
      <body name="right_wheel" pos="0 -0.2 0">
        <joint name="right" type="hinge" axis="0 1 0"/>
        <geom name="right_tyre" type="sphere" size="0.1" mass="0.5" friction="1.2 0.005 0.0001"
              group="3" rgba="0.1 0.1 0.1 0"/>
        <geom name="right_rim" type="cylinder" size="0.1 0.02" zaxis="0 1 0" mass="0" contype="0" conaffinity="0"
              rgba="0.1 0.1 0.1 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="left" joint="left" gear="1"/>
    <motor name="right" joint="right" gear="1"/>
  </actuator>
</mujoco>
