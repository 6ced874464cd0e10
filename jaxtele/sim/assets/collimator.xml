<!--
  Collimator maintenance mock-up (paper 002, Sec. IV-A/B): "removal and replacement of a protection
  cover ... moving towards it, grasping it, unlocking it using a 10 degree clockwise rotation, and
  sliding it from the locking pins", for the Barrett WAM (wam.xml).  Dimensions are a stand-in for
  the paper's 1:1 mock-up, whose drawings are not published.

  Mocap bodies (the task places them by writing data.mocap_pos / data.mocap_quat):
    0  collimator: the tank on its stand.  Its frame (site "collimator") is the task frame of the
       paper, the "origin of collimator base" where the variant Gaussian sits: at the bottom centre
       of the tank, z up, x along the tank.  The two locking pins stand on the tank's top.
    1  cap: the protection cover, a separate body so that the task can carry it with the hand once
       grasped.  Its site "cap" is the grasp point (top centre), z up; seated and locked, the cap
       frame is the collimator frame moved by (0, 0, 0.24); unlocking turns it by 10 deg clockwise
       seen from above (-10 deg about z) before it slides up off the pins.
  Locations: the sites P1 and P2 (world frame, not moved by anything) mark the two collimator
  poses of the experiment; the XML places the collimator and its cap at P1.
    P1: pos (0.60, 0.20, 0.55), yaw 0          P2: pos (0.45, -0.35, 0.45), yaw +0.8 rad
  P0 (the site P0) is the training location of the paper ("The training phase is conducted on location
  P0"), where jaxtele records the demonstrations: pos (0.55, -0.05, 0.50), yaw +0.3 rad.
  The manipulation zone of Sec. IV-D is a sphere of 0.08 m around the cap site.
  No contacts (as in every jaxtele scene): the task decides grasping and locking from poses.
-->
<mujoco model="collimator">
  <include file="wam.xml"/>

  <worldbody>
    <site name="P1" pos="0.60 0.20 0.55" size="0.01" rgba="0 1 0 0.5"/>
    <site name="P2" pos="0.45 -0.35 0.45" euler="0 0 0.8" size="0.01" rgba="0 1 0 0.5"/>
    <site name="P0" pos="0.55 -0.05 0.50" euler="0 0 0.3" size="0.01" rgba="0 1 0 0.5"/>
    <body name="collimator" mocap="true" pos="0.60 0.20 0.55">
      <site name="collimator" size="0.01"/>
      <!-- the tank (1.0 x 0.3 x 0.2 m) and its stand down to the floor -->
      <geom type="box" size="0.5 0.15 0.1" pos="0 0 0.1" rgba="0.6 0.62 0.66 1"/>
      <geom type="box" size="0.08 0.08 0.275" pos="0 0 -0.275" rgba="0.3 0.3 0.35 1"/>
      <!-- locking pins either side of the cap seat -->
      <geom type="cylinder" size="0.006 0.02" pos="0.045 0 0.22" rgba="0.8 0.7 0.2 1"/>
      <geom type="cylinder" size="0.006 0.02" pos="-0.045 0 0.22" rgba="0.8 0.7 0.2 1"/>
    </body>
    <body name="cap" mocap="true" pos="0.60 0.20 0.79">
      <site name="cap" size="0.008" rgba="1 0.5 0 1"/>
      <geom type="cylinder" size="0.06 0.02" pos="0 0 -0.02" rgba="0.9 0.45 0.1 1"/>
      <geom type="box" size="0.015 0.04 0.01" pos="0 0 0.005" rgba="0.9 0.45 0.1 1"/>
    </body>
  </worldbody>
</mujoco>
