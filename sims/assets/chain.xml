<!-- fmplan five-link chain: five hinge joints about the world z axis in series, so the chain moves in the x-y
     plane of a frictionless table (gravity, along -z, does no work on it). One torque motor per joint (five).
     Links 0.2 m each (reach 1 m) and 0.3 kg each, joint damping 0.5 N·m·s/rad and ±0.5 N·m torque on every joint:
     a held torque drives a joint towards about 1 rad/s. Contacts are off (contype and conaffinity 0, contact
     flag disabled) and the hinges unlimited (no constraint rows: MJX runs no solver). Site "tip" is the end of
     link 5. Units: m, kg, s, N·m, rad. -->
<mujoco model="chain">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" type="capsule" size="0.015" mass="0.3" rgba="0.2 0.5 0.8 1"/>
    <joint type="hinge" axis="0 0 1" damping="0.5" armature="0.005" limited="false"/>
    <motor ctrllimited="true" ctrlrange="-0.5 0.5" gear="1"/>
  </default>
  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1"/>
    <geom name="table" type="plane" pos="0 0 -0.05" size="1.5 1.5 0.01" rgba="0.8 0.8 0.75 1"/>
    <body name="link1" pos="0 0 0">
      <joint name="j1"/>
      <geom name="link1" fromto="0 0 0 0.2 0 0"/>
      <body name="link2" pos="0.2 0 0">
        <joint name="j2"/>
        <geom name="link2" fromto="0 0 0 0.2 0 0"/>
        <body name="link3" pos="0.2 0 0">
          <joint name="j3"/>
          <geom name="link3" fromto="0 0 0 0.2 0 0"/>
          <body name="link4" pos="0.2 0 0">
            <joint name="j4"/>
            <geom name="link4" fromto="0 0 0 0.2 0 0"/>
            <body name="link5" pos="0.2 0 0">
              <joint name="j5"/>
              <geom name="link5" fromto="0 0 0 0.2 0 0"/>
              <site name="tip" pos="0.2 0 0" size="0.02"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="j1" joint="j1"/>
    <motor name="j2" joint="j2"/>
    <motor name="j3" joint="j3"/>
    <motor name="j4" joint="j4"/>
    <motor name="j5" joint="j5"/>
  </actuator>
</mujoco>
