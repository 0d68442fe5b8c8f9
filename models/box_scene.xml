<!--
  Box flip with chopsticks (thesis Sec. 4.3.6, Figs. 4.13-4.17): a light box lies flat on the table;
  two chopsticks, each pinched by the pads of a task-frame gripper (chopsticks.xml), are to flip it
  upright (roll gamma from 0 to pi/2 about its long x axis, Eq. 4.6). The box carries an inertial
  sensor (accelerometer "box_acc"; its orientation is read from the body pose), the pads sense
  pressure and the grippers acceleration (Eq. 4.7).

  This scene is built on task-frame tools, not on the arm: the thesis used the PR2's two parallel
  grippers, one chopstick each, and the learned DMP lives in the space of the two chopstick tips
  (12 dimensions), which a single arm with one hand cannot realise.
-->
<mujoco model="box_scene">
  <include file="chopsticks.xml"/>
  <include file="common.xml"/>
  <!-- Stiffer friction (less creep of the pinched chopsticks under soft constraints). Newton
       with 8 iterations, not common.xml's 4: with 4 the solver stopped unconverged when the
       pinched chopsticks pressed on the box, and a few % of the flips exploded (chopstick
       speeds of hundreds of m/s, the box thrown over onto its top), which both the success
       statistics and PI²'s min-max cost normalisation mistook for real outcomes. -->
  <option impratio="10" iterations="8"/>

  <worldbody>
    <!-- Box friction 1.0 (randomised x0.7-1.3 per trial) dominates both of its contacts
         (MuJoCo takes the larger geom friction): a chopstick pushing the near face and sliding
         up it then tips the box about its far bottom edge rather than shoving it across the
         table, for most draws (tipping before sliding needs roughly
         0.06 / (h + 0.12 mu) < mu / (1 + mu^2) for a push at height h). A light (100 g) box. -->
    <geom name="table" type="plane" size="1.5 1.5 0.05" contype="1" conaffinity="1"
          friction="0.8 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
    <body name="box" pos="0.5 0 0.025">
      <freejoint name="box"/>
      <geom name="box_geom" type="box" size="0.1 0.06 0.025" mass="0.1" contype="1" conaffinity="3"
            friction="1.0 0.005 0.0001" rgba="0.8 0.75 0.2 1"/>
      <site name="box_imu" type="box" size="0.01 0.01 0.005" group="3"/>
    </body>
  </worldbody>

  <sensor>
    <accelerometer name="box_acc" site="box_imu"/>
    <!-- Ground truth, not robot signals: does each chopstick touch the box (contacts found)?
         They tell the thesis's failure, the chopsticks slipping off the box (Sec. 5.2.1). -->
    <contact name="chopstick1_box" geom1="chopstick1" geom2="box_geom" data="found" num="1"/>
    <contact name="chopstick2_box" geom1="chopstick2" geom2="box_geom" data="found" num="1"/>
  </sensor>

  <keyframe>
    <!-- chopsticks pinched at 10 N (grip motors) and settled for 3 s, box flat; tip pose
         servos at zero offset -->
    <key name="home" qpos="0 0 -0.0013734 -0.000163388 5.5331e-05 0 0.000194147 0.449906 -0.22 0.118159 0.999822 -0.0187413 0.00209889 -3.83185e-05 0 0 -0.0013734 -0.000163391 5.5331e-05 0 0.000194147 0.549906 -0.219999 0.118159 0.999822 -0.0187339 0.00214808 -3.9225e-05 0.5 0 0.0249891 1 0 0 0"
         ctrl="0 0 0 0 0 0 10 0 0 0 0 0 0 10"/>
  </keyframe>
</mujoco>
