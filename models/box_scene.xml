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
  <!-- Stiffer friction (less creep of the pinched chopsticks under soft constraints). -->
  <option impratio="10"/>

  <worldbody>
    <geom name="table" type="plane" size="1.5 1.5 0.05" contype="1" conaffinity="1"
          friction="0.8 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
    <body name="box" pos="0.5 0 0.025">
      <freejoint name="box"/>
      <geom name="box_geom" type="box" size="0.1 0.06 0.025" mass="0.15" contype="1" conaffinity="3"
            friction="0.7 0.005 0.0001" rgba="0.8 0.75 0.2 1"/>
      <site name="box_imu" type="box" size="0.01 0.01 0.005" group="3"/>
    </body>
  </worldbody>

  <sensor>
    <accelerometer name="box_acc" site="box_imu"/>
  </sensor>

  <keyframe>
    <!-- chopsticks pinched at 10 N (grip motors), box flat; tip pose servos at zero offset -->
    <key name="home" qpos="0 0 -0.0004578 -0.0001635 5.6917e-05 0 3.15771e-05 0.449985 -0.219999 0.119486 0.999997 -0.00231578 0.000314324 -6.14886e-07 0 0 -0.0004578 -0.0001635 5.6917e-05 0 3.15771e-05 0.549985 -0.219999 0.119486 0.999997 -0.00231578 0.000314324 -6.14889e-07 0.5 0 0.0249943 1 0 0 0"
         ctrl="0 0 0 0 0 0 10 0 0 0 0 0 0 10"/>
  </keyframe>
</mujoco>
