<!-- fmplan 7-DoF torque-controlled arm with Sawyer-like proportions (no meshes; capsules only).
     Joint order as on Sawyer: j0 base yaw, j1 shoulder pitch, j2 upper-arm roll, j3 elbow pitch,
     j4 forearm roll, j5 wrist pitch, j6 hand roll. Shoulder at 0.317 m above the base, upper arm and
     forearm 0.4 m each, wrist to tool point 0.22 m: about 1.1 m reach, 18.8 kg of links.
     The base sits at (-0.6, 0, 0) so that the impedance tasks, built around the world origin, lie in
     front of the arm. One torque motor (N m) per joint, no joint limits, no joint friction and no
     self-collision: MJX runs it without constraint rows. Tasks attach to body "ee" / site "ee_site".
     Joint armature 0.05 kg m^2 stands for the motors' rotor inertia. Units: m, kg, s, N, rad. -->
<mujoco model="arm7">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" damping="0" armature="0.05" limited="false"/>
    <geom type="capsule" contype="0" conaffinity="0" rgba="0.75 0.12 0.12 1"/>
    <motor ctrllimited="false" gear="1"/>
  </default>
  <worldbody>
    <light name="top" pos="0 0 2.5" dir="0 0 -1"/>
    <body name="base" pos="-0.6 0 0">
      <geom name="pedestal" type="cylinder" size="0.1 0.13" pos="0 0 0.13" mass="10" rgba="0.3 0.3 0.3 1"/>
      <body name="link0" pos="0 0 0.26">
        <joint name="j0" axis="0 0 1"/>
        <geom name="g0" fromto="0 0 0 0 0 0.057" size="0.075" mass="5.3"/>
        <body name="link1" pos="0.081 0 0.057">
          <joint name="j1" axis="0 1 0"/>
          <geom name="g1" fromto="0 0 0 0 0 0.2" size="0.065" mass="4.5"/>
          <body name="link2" pos="0 0 0.2">
            <joint name="j2" axis="0 0 1"/>
            <geom name="g2" fromto="0 0 0 0 0 0.2" size="0.055" mass="2.5"/>
            <body name="link3" pos="0 0 0.2">
              <joint name="j3" axis="0 1 0"/>
              <geom name="g3" fromto="0 0 0 0 0 0.2" size="0.05" mass="2.2"/>
              <body name="link4" pos="0 0 0.2">
                <joint name="j4" axis="0 0 1"/>
                <geom name="g4" fromto="0 0 0 0 0 0.2" size="0.045" mass="1.8"/>
                <body name="link5" pos="0 0 0.2">
                  <joint name="j5" axis="0 1 0"/>
                  <geom name="g5" fromto="0 0 0 0 0 0.12" size="0.04" mass="1.5"/>
                  <body name="link6" pos="0 0 0.12">
                    <joint name="j6" axis="0 0 1"/>
                    <geom name="g6" fromto="0 0 0 0 0 0.06" size="0.035" mass="0.6"/>
                    <body name="ee" pos="0 0 0.1">
                      <geom name="flange" type="cylinder" size="0.03 0.02" pos="0 0 -0.02" mass="0.4" rgba="0.2 0.2 0.2 1"/>
                      <site name="ee_site" pos="0 0 0" size="0.005"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="tau0" joint="j0"/>
    <motor name="tau1" joint="j1"/>
    <motor name="tau2" joint="j2"/>
    <motor name="tau3" joint="j3"/>
    <motor name="tau4" joint="j4"/>
    <motor name="tau5" joint="j5"/>
    <motor name="tau6" joint="j6"/>
  </actuator>
</mujoco>
