<!--
  Flashlight grasp under pose uncertainty (thesis Sec. 5.3.6, Figs. 5.5-5.8): an upright Maglite-like
  cylinder on the table in front of the arm. "home" is a side pre-grasp 33 cm before the flashlight
  (palm facing +x, finger closing plane horizontal, spread 0: finger 3 opposes fingers 1 and 2), so
  the flashlight can stand up to 24 cm closer than planned with room for the approach (Fig. 5.6's
  "misplaced by up to 23 cm"; the arm's joint limits keep the hand from starting closer to its base).
  jaxasm.sim resets perturb the flashlight's planar position (the 4 cm grid of Fig. 5.6).
  jaxasm.sim.load_scene("flashlight") moves the hand's finger mounts from arm7_hand.xml's 0.04 m to
  0.07 m from the palm axis (SceneInfo.finger_mount, jaxasm.sim.scene.FLASHLIGHT_FINGER_MOUNT): the
  knuckles then sit at the palm's rim and the straight fingers leave 12 cm around the flashlight
  instead of 6 cm. Loading this file directly with MuJoCo gives the narrow hand.
-->
<mujoco model="flashlight_scene">
  <include file="arm7_hand.xml"/>
  <include file="common.xml"/>

  <worldbody>
    <geom name="table" type="plane" size="1.5 1.5 0.05" contype="1" conaffinity="1"
          friction="0.8 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
    <site name="flashlight_nominal" type="cylinder" size="0.03 0.001" pos="0.98 0 0.001" group="3"/>
    <body name="flashlight" pos="0.98 0 0.125">
      <freejoint name="flashlight"/>
      <geom name="flashlight_geom" type="cylinder" size="0.025 0.125" mass="0.45" contype="1"
            conaffinity="3" friction="0.8 0.005 0.0001" rgba="0.1 0.1 0.12 1"/>
      <site name="flashlight" type="sphere" size="0.005" group="3"/>
    </body>
  </worldbody>

  <keyframe>
    <!-- side pre-grasp, hand open, flashlight settled upright -->
    <key name="home" qpos="0 0.8987 0 2.4195 0 -1.7474 1.5708 0 0 0 0 0 0 0 0 0.98 0 0.124924 1 0 0 0"/>
  </keyframe>
</mujoco>
