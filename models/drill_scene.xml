<!--
  Drill to grasp and switch on (thesis Sec. 5.4.5, Figs. 5.9 and 5.15): an upright drill on the
  table, its trigger facing the robot. The trigger is a spring-loaded slider (8 mm travel) whose
  position is sensed ("drill_trigger"); the drill counts as switched on beyond 5 mm. "home" is a
  side pre-grasp as in the flashlight scene. Handle and motor housing are capsules and the trigger
  a sphere (cheap, analytic MJX pairs against the hand capsules; conaffinity 2: they touch the hand
  only); the battery base is the only part resting on the table.
-->
<mujoco model="drill_scene">
  <include file="arm7_hand.xml"/>
  <include file="common.xml"/>

  <worldbody>
    <geom name="table" type="plane" size="1.5 1.5 0.05" contype="1" conaffinity="1"
          friction="0.8 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
    <body name="drill" pos="0.8 0 0">
      <freejoint name="drill"/>
      <geom name="drill_base" type="box" size="0.05 0.04 0.025" pos="0.01 0 0.025" mass="0.6"
            contype="8" conaffinity="1" rgba="0.2 0.2 0.2 1"/>
      <geom name="drill_handle" type="capsule" fromto="0 0 0.06 0 0 0.16" size="0.022" mass="0.3"
            contype="1" conaffinity="2" friction="0.9 0.005 0.0001" rgba="0.1 0.3 0.6 1"/>
      <geom name="drill_housing" type="capsule" fromto="-0.05 0 0.205 0.12 0 0.205" size="0.035"
            mass="0.6" contype="1" conaffinity="2" rgba="0.1 0.3 0.6 1"/>
      <site name="drill" type="sphere" size="0.005" pos="0 0 0.11" group="3"/>
      <body name="drill_trigger" pos="-0.026 0 0.15">
        <joint name="drill_trigger" type="slide" axis="1 0 0" range="0 0.008" stiffness="400"
               springref="-0.002" damping="2" armature="0.01" solreflimit="0.004 1"/>
        <geom name="drill_trigger_geom" type="sphere" size="0.009" mass="0.01" contype="1"
              conaffinity="2" rgba="0.9 0.1 0.1 1"/>
        <site name="drill_switch" type="sphere" size="0.01" group="3"/>
      </body>
    </body>
  </worldbody>

  <sensor>
    <jointpos name="drill_trigger" joint="drill_trigger"/>
  </sensor>

  <keyframe>
    <!-- side pre-grasp, hand open, drill settled on its base, trigger released -->
    <key name="home" qpos="0 0.9419 0 2.3857 0 -1.7568 1.5708 0 0 0 0 0 0 0 0 0.800003 0 -0.000104522 1 0 0.000162395 0 -6.87e-05"/>
  </keyframe>
</mujoco>
