<!-- A 2-link planar arm in the vertical x-z plane, gravity on: shoulder and elbow hinges about y,
     one motor each. M(q) depends on the elbow angle and gravity loads both joints; the
     manipulator of Rodriguez-Angeles & Nijmeijer's synchronisation experiments, in miniature.
     Link 1: 0.5 m, 2 kg; link 2: 0.4 m, 1 kg (total 3 kg; agents.masses scales both). -->
<mujoco model="arm_2link">
  <worldbody>
    <body name="base" pos="0 0 1.2">
      <geom name="mount" type="cylinder" size="0.06 0.04" euler="90 0 0" mass="0" rgba="0.3 0.3 0.3 1"/>
      <body name="link1">
        <joint name="shoulder" type="hinge" axis="0 1 0" damping="0.1"/>
        <geom name="upper" type="capsule" fromto="0 0 0 0.5 0 0" size="0.04" mass="2" rgba="0.2 0.5 0.9 1"/>
        <body name="link2" pos="0.5 0 0">
          <joint name="elbow" type="hinge" axis="0 1 0" damping="0.1"/>
          <geom name="fore" type="capsule" fromto="0 0 0 0.4 0 0" size="0.035" mass="1" rgba="0.9 0.5 0.2 1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="tau_shoulder" joint="shoulder"/>
    <motor name="tau_elbow" joint="elbow"/>
  </actuator>
</mujoco>
