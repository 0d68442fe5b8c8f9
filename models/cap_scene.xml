<!--
  Unscrewing a cap that may or may not come off (thesis Sec. 5.5.3-5.5.4, Figs. 5.20-5.21).

  A bottle stands on the table in front of the arm, on two horizontal slides held by stiff
  position servos ("bottle_x", "bottle_y", 20000 N/m: the thesis's other hand holds it). Still,
  unless the perturbation test of Fig. 5.22 moves the servos' targets (jaxasm/sim/tasks/cap.py).
  Its cap turns on a hinge about the bottle axis ("cap_hinge") and slides along it
  ("cap_slide", 12 cm of travel: off the thread, the cap is lifted off the neck along a guide
  rather than becoming a free body). What keeps the cap on is a real contact: a pin on the cap
  (sphere, radius 3 mm at 2.5 cm from the axis) sits 1 mm below a thread ridge on the neck, eight
  capsule chords covering 240 degrees of the circle (from 0 to 240 degrees about the bottle z
  axis). While the pin is under the ridge, pulling the cap up presses the pin against it; once the
  cap has been turned so far that the pin is past the ridge's end (from about 243 degrees: pulled
  up, the pin slides off the ridge's rounded end), it lifts freely. The cap's initial angle (the qpos of
  cap_hinge, randomised per trial by the cap task's reset, jaxasm/sim/tasks/cap.py) therefore sets how much
  rotation the release needs; the robot cannot see it.

  The hinge's lower limit (0) is the fully screwed-in cap: turning it back tightens it against
  the limit, so the pin can never reach the free side by turning the wrong way.
  The hand grips the knob, a vertical capsule of 2.5 cm radius (capsule-capsule pairs are
  analytic in MJX). Pin and ridge touch only each other (the explicit pairs below); the bottle's
  body is visual (contype = conaffinity = 0), so the only contacts are hand-knob, pin-ridge and
  the table.
  "home": the hand points down 5 cm above the knob, fingers open, cap seated at angle 0.
-->
<mujoco model="cap_scene">
  <include file="arm7_hand.xml"/>
  <include file="common.xml"/>

  <default>
    <default class="thread">
      <geom type="capsule" size="0.003" contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1"/>
    </default>
  </default>

  <worldbody>
    <geom name="table" type="plane" size="1.5 1.5 0.05" contype="1" conaffinity="1"
          friction="0.8 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
    <body name="bottle" pos="0.6 0 0">
      <!-- held by the other hand: stiff horizontal position servos (the perturbation test);
           armature 5 kg: the holding hand's reflected inertia (a light bottle on unloaded slides
           makes the pin-ridge contact softer: 3.1 mm instead of 2.6 mm of rise when held).
           Not a mocap body: MJX (measured) moves a mocap body but leaves its children, the cap,
           where they were. -->
      <joint name="bottle_x" type="slide" axis="1 0 0" damping="500" armature="5"/>
      <joint name="bottle_y" type="slide" axis="0 1 0" damping="500" armature="5"/>
      <geom name="bottle_body" type="cylinder" size="0.035 0.07" pos="0 0 0.07" contype="0"
            conaffinity="0" rgba="0.2 0.5 0.8 0.6"/>
      <geom name="bottle_neck" type="cylinder" size="0.02 0.015" pos="0 0 0.155" contype="0"
            conaffinity="0" rgba="0.2 0.5 0.8 0.6"/>
      <site name="bottle" type="sphere" size="0.005" pos="0 0 0.17" group="3"/>
      <geom name="thread_0" class="thread" fromto="0.02500 0.00000 0.177 0.02165 0.01250 0.177"/>
      <geom name="thread_1" class="thread" fromto="0.02165 0.01250 0.177 0.01250 0.02165 0.177"/>
      <geom name="thread_2" class="thread" fromto="0.01250 0.02165 0.177 0.00000 0.02500 0.177"/>
      <geom name="thread_3" class="thread" fromto="0.00000 0.02500 0.177 -0.01250 0.02165 0.177"/>
      <geom name="thread_4" class="thread" fromto="-0.01250 0.02165 0.177 -0.02165 0.01250 0.177"/>
      <geom name="thread_5" class="thread" fromto="-0.02165 0.01250 0.177 -0.02500 0.00000 0.177"/>
      <geom name="thread_6" class="thread" fromto="-0.02500 0.00000 0.177 -0.02165 -0.01250 0.177"/>
      <geom name="thread_7" class="thread" fromto="-0.02165 -0.01250 0.177 -0.01250 -0.02165 0.177"/>
      <body name="cap" pos="0 0 0.17">
        <joint name="cap_hinge" type="hinge" axis="0 0 1" range="0 7" damping="0.02" armature="1e-4"/>
        <joint name="cap_slide" type="slide" axis="0 0 1" range="0 0.12" damping="0.05"
               armature="1e-3"/>
        <geom name="cap_skirt" type="cylinder" size="0.03 0.006" pos="0 0 0.004" contype="0"
              conaffinity="0" mass="0.02" rgba="0.9 0.6 0.1 1"/>
        <geom name="cap_knob" type="capsule" fromto="0 0 0.012 0 0 0.03" size="0.025" mass="0.04"
              contype="1" conaffinity="2" friction="1.2 0.01 0.0001" rgba="0.9 0.6 0.1 1"/>
        <geom name="cap_pin" type="sphere" size="0.003" pos="0.025 0 0" mass="0.002"
              contype="0" conaffinity="0" friction="0.3 0.005 0.0001" rgba="0.1 0.1 0.1 1"/>
        <site name="cap" type="sphere" size="0.005" pos="0 0 0.021" group="3"/>
      </body>
    </body>
  </worldbody>

  <!-- Pin and ridge touch through explicit pairs: the cap is a child of the bottle, and MuJoCo
       filters contacts between a body and its parent once the parent is not welded to the world.
       condim and friction are what the dynamic contact of the two geoms had (the larger of
       each: the ridge's default 1, 0.005, 0.0001 against the pin's 0.3, 0.005, 0.0001). -->
  <contact>
    <pair geom1="cap_pin" geom2="thread_0" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair geom1="cap_pin" geom2="thread_1" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair geom1="cap_pin" geom2="thread_2" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair geom1="cap_pin" geom2="thread_3" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair geom1="cap_pin" geom2="thread_4" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair geom1="cap_pin" geom2="thread_5" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair geom1="cap_pin" geom2="thread_6" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair geom1="cap_pin" geom2="thread_7" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
  </contact>

  <actuator>
    <position name="bottle_x" joint="bottle_x" kp="20000" ctrlrange="-0.1 0.1"/>
    <position name="bottle_y" joint="bottle_y" kp="20000" ctrlrange="-0.1 0.1"/>
  </actuator>

  <sensor>
    <jointpos name="cap_angle" joint="cap_hinge"/>
    <jointpos name="cap_height" joint="cap_slide"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="0 0.56621 0 1.6482 0 0.92719 0.7 0 0 0 0 0 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
