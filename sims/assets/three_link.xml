<!-- fmplan planar three-link arm: three hinge joints about the world z axis, so the arm moves in the x-y plane
     of a frictionless table (gravity, along -z, does no work on it). One torque motor per joint.
     Links 0.4, 0.35 and 0.25 m (reach 1 m), masses 1, 0.6 and 0.3 kg, joint damping 2, 1.5 and 1 N·m·s/rad
     and ±3, ±2, ±1 N·m torque: a held torque drives each joint towards about 1-1.5 rad/s. Contacts are off
     (contype and conaffinity 0, contact flag disabled) and the hinges unlimited (no constraint rows: MJX runs
     no solver). Site "ee_site" is the end-effector at the tip of link 3. Units: m, kg, s, N·m, rad. -->
<mujoco model="three_link">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" type="capsule" size="0.02"/>
    <joint type="hinge" axis="0 0 1" armature="0.01" limited="false"/>
    <motor ctrllimited="true" gear="1"/>
  </default>
  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1"/>
    <geom name="table" type="plane" pos="0 0 -0.05" size="1.5 1.5 0.01" rgba="0.8 0.8 0.75 1"/>
    <body name="link1" pos="0 0 0">
      <joint name="shoulder" damping="2"/>
      <geom name="link1" fromto="0 0 0 0.4 0 0" mass="1.0" rgba="0.2 0.4 0.8 1"/>
      <body name="link2" pos="0.4 0 0">
        <joint name="elbow" damping="1.5"/>
        <geom name="link2" fromto="0 0 0 0.35 0 0" mass="0.6" rgba="0.2 0.6 0.8 1"/>
        <body name="link3" pos="0.35 0 0">
          <joint name="wrist" damping="1"/>
          <geom name="link3" fromto="0 0 0 0.25 0 0" mass="0.3" rgba="0.2 0.8 0.8 1"/>
          <site name="ee_site" pos="0.25 0 0" size="0.02"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder" ctrlrange="-3 3"/>
    <motor name="elbow" joint="elbow" ctrlrange="-2 2"/>
    <motor name="wrist" joint="wrist" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
