<!--
  Sensor head of the ARM-S robot (thesis Sec. 6.2, App. A.3, Figs. 6.2-6.3): two pan/tilt units
  stacked on a neck post beside the arm, stereo camera sites on the upper tilt link, and a spring
  that counterbalances the under-dimensioned upper tilt motor. The spring is a spatial tendon whose
  moment arm changes with the tilt angle, and the upper tilt servo is soft, so the camera's true pose
  departs from the rigid forward model in a configuration-dependent, non-linear way: the residual
  the GP of Sec. 6.2.2 learns. A planar calibration target (4 x 8 markers, Fig. 6.2 left) lies on
  the table.

  Camera sites "cam_left"/"cam_right" use the optical convention (z forward, x right, y down);
  the MuJoCo camera "head_cam" (looking along its -z) renders the left view.
-->
<mujoco model="head_scene">
  <include file="arm7_hand.xml"/>
  <include file="common.xml"/>

  <default>
    <default class="ptu">
      <joint type="hinge" damping="0.5" armature="0.02"/>
      <position kp="150" ctrlrange="-3.1 3.1"/>
      <geom contype="0" conaffinity="0" rgba="0.3 0.3 0.32 1"/>
    </default>
  </default>

  <worldbody>
    <geom name="table" type="plane" size="1.5 1.5 0.05" contype="1" conaffinity="1"
          friction="0.8 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
    <body name="neck" pos="-0.1 0.35 0" childclass="ptu">
      <geom name="neck_post" type="capsule" fromto="0 0 -0.2 0 0 0.5" size="0.03"/>
      <body name="lower_pan" pos="0 0 0.52">
        <inertial pos="0 0 0.03" mass="0.6" diaginertia="0.001 0.001 0.001"/>
        <joint name="lower_pan" axis="0 0 1" range="-2.8 2.8"/>
        <geom name="lower_pan_geom" type="box" size="0.04 0.03 0.03" pos="0 0 0.03"/>
        <body name="lower_tilt" pos="0 0 0.07">
          <inertial pos="0 0 0.05" mass="0.6" diaginertia="0.001 0.001 0.001"/>
          <joint name="lower_tilt" axis="0 1 0" range="-0.6 0.6"/>
          <geom name="lower_tilt_geom" type="box" size="0.03 0.04 0.05" pos="0 0 0.05"/>
          <body name="upper_pan" pos="0 0 0.11">
            <inertial pos="0 0 0.03" mass="0.5" diaginertia="0.0008 0.0008 0.0008"/>
            <joint name="upper_pan" axis="0 0 1" range="-2.8 2.8"/>
            <geom name="upper_pan_geom" type="box" size="0.035 0.03 0.03" pos="0 0 0.03"/>
            <site name="spring_anchor" type="sphere" size="0.006" pos="-0.06 0 0.02" group="3"/>
            <body name="upper_tilt" pos="0 0 0.07">
              <!-- Cameras ahead of the tilt axis: gravity pitches the head down. -->
              <inertial pos="0.05 0 0.02" mass="1.2" diaginertia="0.004 0.003 0.004"/>
              <joint name="upper_tilt" axis="0 1 0" range="-0.5 1.4"/>
              <geom name="camera_bar" type="box" size="0.04 0.11 0.025" pos="0.04 0 0.02"/>
              <site name="spring_lever" type="sphere" size="0.006" pos="-0.05 0 0.07" group="3"/>
              <!-- Optical frames: z forward (+x of the link), x right (-y), y down (-z). -->
              <site name="cam_left" type="box" size="0.005 0.005 0.01" pos="0.085 0.06 0.02"
                    xyaxes="0 -1 0 0 0 -1" group="3"/>
              <site name="cam_right" type="box" size="0.005 0.005 0.01" pos="0.085 -0.06 0.02"
                    xyaxes="0 -1 0 0 0 -1" group="3"/>
              <camera name="head_cam" pos="0.085 0.06 0.02" xyaxes="0 -1 0 0 0 1" fovy="50"/>
            </body>
          </body>
        </body>
      </body>
    </body>
    <!-- Calibration target: 4 rows x 8 markers, 6 cm apart, on the table in front of the head. -->
    <body name="calib_target" pos="0.6 0.1 0.001">
      <site name="target_origin" type="box" size="0.25 0.1 0.0005" pos="0.21 0.09 0" rgba="1 1 1 1"/>
      <site name="m00" pos="0.00 0.00 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m01" pos="0.06 0.00 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m02" pos="0.12 0.00 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m03" pos="0.18 0.00 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m04" pos="0.24 0.00 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m05" pos="0.30 0.00 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m06" pos="0.36 0.00 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m07" pos="0.42 0.00 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m10" pos="0.00 0.06 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m11" pos="0.06 0.06 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m12" pos="0.12 0.06 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m13" pos="0.18 0.06 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m14" pos="0.24 0.06 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m15" pos="0.30 0.06 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m16" pos="0.36 0.06 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m17" pos="0.42 0.06 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m20" pos="0.00 0.12 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m21" pos="0.06 0.12 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m22" pos="0.12 0.12 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m23" pos="0.18 0.12 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m24" pos="0.24 0.12 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m25" pos="0.30 0.12 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m26" pos="0.36 0.12 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m27" pos="0.42 0.12 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m30" pos="0.00 0.18 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m31" pos="0.06 0.18 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m32" pos="0.12 0.18 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m33" pos="0.18 0.18 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m34" pos="0.24 0.18 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m35" pos="0.30 0.18 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m36" pos="0.36 0.18 0" size="0.01" rgba="0 0 0 1"/>
      <site name="m37" pos="0.42 0.18 0" size="0.01" rgba="0 0 0 1"/>
    </body>
  </worldbody>

  <tendon>
    <!-- Counterbalance spring: pulls the back of the upper tilt link down (head up). -->
    <spatial name="tilt_spring" stiffness="100" springlength="0.02" width="0.003"
             rgba="0.9 0.7 0.1 1">
      <site site="spring_anchor"/>
      <site site="spring_lever"/>
    </spatial>
  </tendon>

  <actuator>
    <position name="lower_pan" joint="lower_pan" class="ptu"/>
    <position name="lower_tilt" joint="lower_tilt" class="ptu"/>
    <position name="upper_pan" joint="upper_pan" class="ptu"/>
    <!-- Under-dimensioned upper tilt stepper: a soft servo that the spring has to help. -->
    <position name="upper_tilt" joint="upper_tilt" class="ptu" kp="12"/>
  </actuator>

  <sensor>
    <jointpos name="lower_pan_pos" joint="lower_pan"/>
    <jointpos name="lower_tilt_pos" joint="lower_tilt"/>
    <jointpos name="upper_pan_pos" joint="upper_pan"/>
    <jointpos name="upper_tilt_pos" joint="upper_tilt"/>
    <framepos name="cam_left_pos" objtype="site" objname="cam_left"/>
    <framequat name="cam_left_quat" objtype="site" objname="cam_left"/>
  </sensor>

  <keyframe>
    <!-- arm above the table, hand pointing down; head straight (servos settled under gravity and spring) -->
    <key name="home" qpos="0 0.4237 0 1.7354 0 0.9409 0 0 0 0 0 0 0 0 0 0 0.00407462 0 0.00261166"/>
  </keyframe>
</mujoco>
