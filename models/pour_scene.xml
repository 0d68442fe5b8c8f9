<!--
  Grasp, pour and place (thesis Sec. 4.2, Figs. 4.4-4.6): a slim bottle stands on the table in
  front of the arm (where the flashlight scene has its flashlight), a cup to its left and an
  obstacle marker between them. Cup and obstacle are sites (the pour and the avoidance act on the
  end-effector plan; nothing collides with them), so the scene stays as lean as the flashlight's.
  "home" is the side pre-grasp of the flashlight scene with the bottle settled upright.
-->
<mujoco model="pour_scene">
  <include file="arm7_hand.xml"/>
  <include file="common.xml"/>

  <worldbody>
    <geom name="table" type="plane" size="1.5 1.5 0.05" contype="1" conaffinity="1"
          friction="0.8 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
    <body name="bottle" pos="0.78 0 0.1">
      <freejoint name="bottle"/>
      <geom name="bottle_geom" type="cylinder" size="0.025 0.1" mass="0.25" contype="1"
            conaffinity="3" friction="1.0 0.005 0.0001" rgba="0.8 0.1 0.1 1"/>
      <site name="bottle_top" type="sphere" size="0.008" pos="0 0 0.1" group="3"/>
    </body>
    <body name="cup" pos="0.70 0.30 0">
      <geom name="cup_shell" type="cylinder" size="0.04 0.05" pos="0 0 0.05" contype="0"
            conaffinity="0" rgba="0.1 0.7 0.2 0.5"/>
      <site name="cup_rim" type="sphere" size="0.006" pos="0 0 0.1" group="3"/>
    </body>
    <!-- On the hand's uncoupled pour path (which runs GRASP_OFFSET = 3 cm before the bottle's
         axis, jaxasm/sim/tasks/pour.py): without the coupling term the plan hits it. -->
    <site name="obstacle" type="sphere" size="0.025" pos="0.715 0.13 0.24" rgba="0.2 0.3 0.9 0.6"/>
    <site name="place" type="cylinder" size="0.03 0.001" pos="0.725 0.15 0.001" rgba="1 1 1 0.5"/>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0 0.8987 0 2.4195 0 -1.7474 1.5708 0 0 0 0 0 0 0 0 0.78 0 0.0999 1 0 0 0"/>
  </keyframe>
</mujoco>
