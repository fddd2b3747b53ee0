<!-- The contact-rich push world (sims/push_contact.py): a box on a table and a pusher that pushes it,
     all through MuJoCo contacts. Sizes, masses and the table's friction here are the defaults of
     sims.push.PushConfig; PushContactWorld sets them from its PushConfig before compiling (MjSpec).

     Box: a free body (6 DOF) resting on the table plane; MuJoCo's box-plane collision gives one contact
     per corner, so the table resists the box's turning through the corners' sliding friction.
     Pusher: a sphere on two horizontal slide joints at the box's mid-height, driven by two motors
     (world-frame force, N); it touches the box only (explicit pairs below, every geom's contype 0).

     Contacts: explicit pairs. box-table: condim 3 (sliding friction at each corner contact; torsion about
     the vertical comes from the four corners' lever arms, so condim 4's per-contact spin friction would
     count it twice). pusher-box: condim 3 (the sphere can stick or slip along the side; a 2 cm tip has
     negligible spin friction). Cone: elliptic, the isotropic Coulomb cone |f_t| <= mu f_n (a pyramidal cone
     with 4 edges makes the limit depend on the slip direction in the contact frame by up to sqrt 2, so a
     box would slide differently by heading); impratio 10 stiffens friction against the soft contacts'
     creep while sticking. -->
<mujoco model="fmplan_push_contact">
  <option timestep="0.005" integrator="implicitfast" cone="elliptic" impratio="10" gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" pos="5 5 0" size="5 5 0.01" rgba="0.8 0.8 0.75 1"/>
    <body name="box" pos="5 5 0.05">
      <freejoint name="box"/>
      <geom name="box" type="box" size="0.15 0.15 0.05" mass="0.2" rgba="0.2 0.4 0.8 1"/>
    </body>
    <body name="pusher" pos="0 0 0.05">
      <joint name="pusher_x" type="slide" axis="1 0 0"/>
      <joint name="pusher_y" type="slide" axis="0 1 0"/>
      <geom name="pusher" type="sphere" size="0.02" mass="0.05" rgba="0.9 0.3 0.2 1"/>
    </body>
  </worldbody>
  <contact>
    <pair name="box_table" geom1="box" geom2="table" condim="3" friction="0.48 0.48 0.005 0.0001 0.0001"/>
    <pair name="pusher_box" geom1="pusher" geom2="box" condim="3" friction="0.3 0.3 0.005 0.0001 0.0001"/>
  </contact>
  <actuator>
    <motor name="fx" joint="pusher_x" gear="1" ctrllimited="true" ctrlrange="-10 10"/>
    <motor name="fy" joint="pusher_y" gear="1" ctrllimited="true" ctrlrange="-10 10"/>
  </actuator>
</mujoco>
