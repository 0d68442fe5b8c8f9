<!--
  Side grasp of a misplaced cup (thesis Sec. 5.3.6, Fig. 5.3 left and Fig. 5.7): the flashlight
  scene's arm, hand and home pose, with a wide, stable cup (9 cm across, 18 cm tall, 0.3 kg: a
  travel mug, tall enough for the side pre-grasp at 15 cm height) where the flashlight stands.
  jaxasm.sim.load_scene("cup") widens the finger mounts like the flashlight scene's.
-->
<mujoco model="cup_scene">
  <include file="arm7_hand.xml"/>
  <include file="common.xml"/>

  <worldbody>
    <geom name="table" type="plane" size="1.5 1.5 0.05" contype="1" conaffinity="1"
          friction="0.8 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
    <site name="cup_nominal" type="cylinder" size="0.05 0.001" pos="0.98 0 0.001" group="3"/>
    <body name="cup" pos="0.98 0 0.09">
      <freejoint name="cup"/>
      <geom name="cup_geom" type="cylinder" size="0.045 0.09" mass="0.3" contype="1"
            conaffinity="3" friction="0.8 0.005 0.0001" rgba="0.75 0.1 0.1 1"/>
      <site name="cup" type="sphere" size="0.005" group="3"/>
    </body>
  </worldbody>

  <keyframe>
    <!-- side pre-grasp, hand open, cup settled upright -->
    <key name="home" qpos="0 0.8987 0 2.4195 0 -1.7474 1.5708 0 0 0 0 0 0 0 0 0.98 0 0.09 1 0 0 0"/>
  </keyframe>
</mujoco>
