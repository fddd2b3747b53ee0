<!-- fmplan acrobot: two hinges about the world y axis (a double pendulum in the vertical x-z plane under
     gravity) with a torque motor on the second joint (the elbow) only: underactuated, the shoulder is
     driven only through the links' coupling. q = (0, 0) hangs straight down. Capsule links of 0.5 m and
     1 kg each; the elbow motor gives ±2 N·m. Joint damping 0.1 N·m·s/rad on both hinges bleeds the energy of
     a random state. Contacts are off and the hinges unlimited (no constraint rows). Site "tip" is the end of
     link 2. Units: m, kg, s, N·m, rad. -->
<mujoco model="acrobot">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" type="capsule" size="0.02"/>
    <joint type="hinge" axis="0 1 0" damping="0.1" armature="0.005" limited="false"/>
    <motor ctrllimited="true" ctrlrange="-2 2" gear="1"/>
  </default>
  <worldbody>
    <light name="side" pos="0 -3 1" dir="0 1 0"/>
    <body name="link1" pos="0 0 1.2">
      <joint name="shoulder"/>
      <geom name="link1" fromto="0 0 0 0 0 -0.5" mass="1.0" rgba="0.2 0.4 0.8 1"/>
      <body name="link2" pos="0 0 -0.5">
        <joint name="elbow"/>
        <geom name="link2" fromto="0 0 0 0 0 -0.5" mass="1.0" rgba="0.2 0.6 0.8 1"/>
        <site name="tip" pos="0 0 -0.5" size="0.02"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="elbow" joint="elbow"/>
  </actuator>
</mujoco>
