<!-- fmplan pendulum: one hinge about the world y axis, so the pole swings in the vertical x-z plane under
     gravity; q = 0 hangs straight down, q = π stands up. A capsule pole of 0.5 m and 1 kg (its centre of mass
     0.25 m from the pivot, so the largest gravity torque is m g l_c = 2.45 N·m) and a torque motor of ±1 N·m:
     less than half of what holding it horizontal takes, so no torque swings it up in one step and a swing-up
     needs pumping over several. Joint damping 0.1 N·m·s/rad bleeds the energy of a random state; the pole
     falling from upright reaches about 10 rad/s at the bottom. Contacts are off and the hinge unlimited (no
     constraint rows: MJX runs no solver). Units: m, kg, s, N·m, rad. -->
<mujoco model="pendulum">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" type="capsule" size="0.02"/>
    <joint type="hinge" axis="0 1 0" damping="0.1" armature="0.005" limited="false"/>
    <motor ctrllimited="true" ctrlrange="-1 1" gear="1"/>
  </default>
  <worldbody>
    <light name="side" pos="0 -3 1" dir="0 1 0"/>
    <body name="pole" pos="0 0 1">
      <joint name="hinge"/>
      <geom name="pole" fromto="0 0 0 0 0 -0.5" mass="1.0" rgba="0.2 0.4 0.8 1"/>
      <site name="tip" pos="0 0 -0.5" size="0.02"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="hinge" joint="hinge"/>
  </actuator>
</mujoco>
