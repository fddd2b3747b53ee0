<!-- fmplan planar two-link arm: two hinge joints about the world z axis, so the arm moves in the x-y plane
     of a frictionless table (gravity, along -z, does no work on it). One torque motor per joint.
     Links 0.5 m each (reach 1 m), masses 1 kg and 0.5 kg, joint damping 3 N·m·s/rad and ±3 N·m torque:
     a held torque drives a joint towards 1 rad/s with a time constant of at most ~0.13 s, so the state stays
     within about ±1.1 rad/s. Contacts are off and the hinges unlimited (no constraint rows: MJX runs no
     solver). Site "ee_site" is the end-effector at the tip of link 2. Site "hazard" only shows the
     obstacle disc of sims/two_link.py (centre (0.6, 0) m, radius 0.15 m); sites never collide, so the
     arm meets the hazard only through a planner's cost. Units: m, kg, s, N·m, rad. -->
<mujoco model="two_link">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" type="capsule" size="0.025"/>
    <joint type="hinge" axis="0 0 1" damping="3" armature="0.01" limited="false"/>
    <motor ctrllimited="true" ctrlrange="-3 3" gear="1"/>
  </default>
  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1"/>
    <geom name="table" type="plane" pos="0 0 -0.05" size="1.5 1.5 0.01" rgba="0.8 0.8 0.75 1"/>
    <site name="hazard" type="cylinder" pos="0.6 0 -0.04" size="0.15 0.005" rgba="0.9 0.2 0.2 0.5"/>
    <body name="link1" pos="0 0 0">
      <joint name="shoulder"/>
      <geom name="link1" fromto="0 0 0 0.5 0 0" mass="1.0" rgba="0.2 0.4 0.8 1"/>
      <body name="link2" pos="0.5 0 0">
        <joint name="elbow"/>
        <geom name="link2" fromto="0 0 0 0.5 0 0" mass="0.5" rgba="0.2 0.6 0.8 1"/>
        <site name="ee_site" pos="0.5 0 0" size="0.02"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder"/>
    <motor name="elbow" joint="elbow"/>
  </actuator>
</mujoco>
