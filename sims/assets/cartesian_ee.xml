<!-- fmplan Cartesian end-effector: a 1 kg mass on three orthogonal slide joints (world x, y, z), one force
     actuator (N) per axis. The fast default end-effector of the impedance tasks: it has no contacts, joint
     limits or friction loss, so MJX runs it without constraint rows. Tasks add springs, sponges and boards
     to body "ee" / site "ee_site" through mujoco.MjSpec (sims/tasks/). Units: m, kg, s, N. -->
<mujoco model="cartesian_ee">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0"/>
    <joint type="slide" damping="0" armature="0" limited="false"/>
    <motor ctrllimited="false" gear="1"/>
  </default>
  <worldbody>
    <light name="top" pos="0 0 2" dir="0 0 -1"/>
    <body name="ee" pos="0 0 0">
      <joint name="slide_x" axis="1 0 0"/>
      <joint name="slide_y" axis="0 1 0"/>
      <joint name="slide_z" axis="0 0 1"/>
      <geom name="ee_mass" type="sphere" size="0.02" mass="1.0" rgba="0.8 0.2 0.2 1"/>
      <site name="ee_site" pos="0 0 0" size="0.005"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="force_x" joint="slide_x"/>
    <motor name="force_y" joint="slide_y"/>
    <motor name="force_z" joint="slide_z"/>
  </actuator>
</mujoco>
