<!--
  The peg-in-hole scene with contacts between the peg and the slot (a misaligned peg
  must jam).  Identical to scene_peg_in_hole.xml except the contact bits: the peg's capsule has
  contype 2 / conaffinity 0, the slot's five boxes contype 0 / conaffinity 2, so the only contact
  pairs are peg-slot (capsule-box: MJX's capsule_convex); every robot geom keeps 0 / 0.  The
  bodies stay welded to the grippers: a contact force reaches the arms' position servos.
-->
<mujoco model="scene_peg_in_hole_contact">
  <include file="ur3_dual.xml"/>

  <worldbody>
    <body name="table" pos="0.45 0 0.725">
      <geom type="box" size="0.3 0.6 0.025" rgba="0.55 0.4 0.25 1"/>
    </body>

    <!-- The two bodies below are copied out of this file on their own, without the defaults above,
         so their geoms spell out contype/conaffinity = 0 and the bodies gravcomp = 1. -->
    <!-- pose relative to right_gripper (flange frame): held between the fingers, along +z -->
    <body name="peg" pos="0 0 0.06" gravcomp="1">
      <geom type="capsule" fromto="0 0 0 0 0 0.088" size="0.012" rgba="0.8 0.6 0.2 1" mass="0.05" contype="2" conaffinity="0"/>
      <site name="peg_tip" pos="0 0 0.1" size="0.005" rgba="1 0 0 1"/>
    </body>

    <!-- pose relative to left_gripper (flange frame): a square tube open along +z -->
    <body name="slot" pos="0 0 0.06" gravcomp="1">
      <geom type="box" size="0.026 0.026 0.005" pos="0 0 0.005" rgba="0.3 0.6 0.8 1" mass="0.02" contype="0" conaffinity="2"/>
      <geom type="box" size="0.005 0.026 0.04" pos="0.021 0 0.05" rgba="0.3 0.6 0.8 1" mass="0.02" contype="0" conaffinity="2"/>
      <geom type="box" size="0.005 0.026 0.04" pos="-0.021 0 0.05" rgba="0.3 0.6 0.8 1" mass="0.02" contype="0" conaffinity="2"/>
      <geom type="box" size="0.016 0.005 0.04" pos="0 0.021 0.05" rgba="0.3 0.6 0.8 1" mass="0.02" contype="0" conaffinity="2"/>
      <geom type="box" size="0.016 0.005 0.04" pos="0 -0.021 0.05" rgba="0.3 0.6 0.8 1" mass="0.02" contype="0" conaffinity="2"/>
      <site name="slot_bottom" pos="0 0 0.01" size="0.005" rgba="0 0 1 1"/>
      <site name="slot_entry" pos="0 0 0.09" size="0.005" rgba="0 0 1 1"/>
    </body>
  </worldbody>
</mujoco>
