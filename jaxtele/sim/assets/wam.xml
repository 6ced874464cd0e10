<!--
  Barrett WAM 7-DoF arm with a three-finger hand (paper 002: "two Barrett WAM 7-DOF robots ... The
  WAM pictured on the right acts as the slave and is equipped with a three fingered hand (Barrett
  BH8-280)").  One arm, named "wam".

  Kinematics: Barrett's published standard DH table for the 7-DoF WAM (Barrett support wiki,
    "WAM Kinematics, Joint Ranges, Conversion Factors"; the same numbers in libbarrett's wam7
    configuration and in DQ Robotics' WAM model):
      i      1      2      3       4      5      6      7
      a      0      0      0.045  -0.045  0      0      0
      alpha -pi/2   pi/2  -pi/2    pi/2  -pi/2   pi/2   0
      d      0      0      0.55    0      0.3    0      0.06
      theta offsets all 0.
    Standard DH: T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i).  Each body below is the frame of link
    i-1 turned by its own hinge about local z; its child sits at pos (a_i, 0, d_i), euler
    (alpha_i, 0, 0).  Frame 0 (the intersection of the J1 and J2 axes) is the arm's base frame
    (site wam_base), 0.346 m above the mounting plate; here at world (0, 0, 1.0) on a pedestal.
    Frame 7 is the tool plate (site wam_flange).  With every joint at 0 the arm points straight up.
  Joint ranges (Barrett, rad; degrees approximately):
    J1 +-2.6 (+-150)   J2 +-2.0 (+-113)   J3 +-2.8 (+-157)   J4 -0.9..3.1 (-50..180)
    J5 -4.76..1.24 (-273..71)   J6 +-1.6 (+-90)   J7 +-3.0 (+-172)
  Link masses: Barrett's WAM inertial specifications (libbarrett wam7 dynamics): 10.77, 3.87, 1.80,
    2.40, 0.124, 0.418, 0.069 kg for links 1..7; the inertias here are those of the capsule shapes
    (not the CAD tensors); gravity compensation stands in for the WAM's own.
  Hand: a BH8-280-like stand-in: a palm cylinder (0.08 m along the tool z) and three fingers, F1 and
    F2 side by side opposite F3, each one hinge 0..2.44 rad (0..140 deg flexion, the BH8's range),
    each with its own position actuator (jaxtele.sim.control drives them from one grasp command).
    The tool centre point wam_ee sits 0.14 m beyond the tool plate, between the finger tips when
    they close (an approximation, not a Barrett figure); z = approach direction.
  Actuators: position servos; gains, damping, armature and force ranges are chosen for a stable
    2 ms MJX step, not taken from a data sheet.

  MJX notes: primitive geoms only, every geom has contype = conaffinity = 0 (no contacts), joint-limit
  constraints disabled (the controller clips targets to the limits and ctrlrange clamps them), so
  the constraint solver never runs; gravity compensation on every robot body.
  Site conventions (jaxtele.sim.robots): wam_ee (tool centre point), wam_base (frame 0),
  wam_flange (tool plate, frame 7).
-->
<mujoco model="wam">
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>
  <option timestep="0.002" iterations="5" ls_iterations="8" integrator="implicitfast">
    <flag limit="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.85 0.85 0.85 1"/>
    <default class="wam">
      <joint axis="0 0 1" damping="1.0" armature="0.2"/>
      <position kp="600" kv="60" forcerange="-80 80"/>
      <default class="wam_wrist">
        <joint damping="0.1" armature="0.02"/>
        <position kp="60" kv="3" forcerange="-12 12"/>
      </default>
    </default>
    <default class="bh_finger">
      <joint axis="1 0 0" range="0 2.44" damping="0.05" armature="0.005"/>
      <position kp="5" kv="0.2" ctrlrange="0 2.44" forcerange="-5 5"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.11" size="0.011" rgba="0.25 0.25 0.25 1" mass="0.08"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="3 3 0.05" rgba="0.9 0.9 0.9 1"/>
    <body name="pedestal">
      <geom type="box" size="0.15 0.15 0.327" pos="0 0 0.327" rgba="0.3 0.3 0.35 1"/>
    </body>
    <!-- frame 0 of the DH table; the base housing reaches 0.346 m down to the mounting plate -->
    <body name="wam_base" pos="0 0 1.0">
      <site name="wam_base" size="0.01"/>
      <geom type="box" size="0.1 0.1 0.15" pos="0 0 -0.196" rgba="0.85 0.85 0.85 1"/>
      <body name="wam_link1" gravcomp="1" childclass="wam">
        <joint name="wam_j1" range="-2.6 2.6"/>
        <inertial pos="0 0 -0.05" mass="10.77" diaginertia="0.13 0.13 0.09"/>
        <geom type="cylinder" size="0.09 0.08" pos="0 0 -0.05"/>
        <body name="wam_link2" euler="-1.57079632679 0 0" gravcomp="1">
          <joint name="wam_j2" range="-2.0 2.0"/>
          <inertial pos="0 0 0" mass="3.87" diaginertia="0.021 0.021 0.014"/>
          <geom type="capsule" fromto="0 0 -0.08 0 0 0.08" size="0.07"/>
          <body name="wam_link3" euler="1.57079632679 0 0" gravcomp="1">
            <joint name="wam_j3" range="-2.8 2.8"/>
            <inertial pos="0 0 0.3" mass="1.80" diaginertia="0.06 0.06 0.002"/>
            <geom type="capsule" fromto="0 0 0.05 0 0 0.5" size="0.045"/>
            <geom type="cylinder" fromto="0.045 0 0.55 0.045 0 0.5" size="0.05"/>
            <body name="wam_link4" pos="0.045 0 0.55" euler="-1.57079632679 0 0" gravcomp="1">
              <joint name="wam_j4" range="-0.9 3.1"/>
              <inertial pos="-0.045 -0.15 0" mass="2.40" diaginertia="0.02 0.002 0.02"/>
              <geom type="capsule" fromto="0 0 -0.05 0 0 0.05" size="0.05"/>
              <body name="wam_link5" pos="-0.045 0 0" euler="1.57079632679 0 0" gravcomp="1" childclass="wam_wrist">
                <joint name="wam_j5" range="-4.76 1.24"/>
                <inertial pos="0 0 0.2" mass="0.124" diaginertia="0.0005 0.0005 0.0001"/>
                <geom type="capsule" fromto="0 0 0.04 0 0 0.26" size="0.04"/>
                <body name="wam_link6" pos="0 0 0.3" euler="-1.57079632679 0 0" gravcomp="1">
                  <joint name="wam_j6" range="-1.6 1.6"/>
                  <inertial pos="0 0 0" mass="0.418" diaginertia="0.0006 0.0006 0.0005"/>
                  <geom type="sphere" size="0.045"/>
                  <body name="wam_link7" euler="1.57079632679 0 0" gravcomp="1">
                    <joint name="wam_j7" range="-3.0 3.0"/>
                    <inertial pos="0 0 0.04" mass="0.069" diaginertia="0.00005 0.00005 0.00005"/>
                    <geom type="cylinder" size="0.03 0.02" pos="0 0 0.04"/>
                    <!-- frame 7: the tool plate at d7 = 0.06; the hand hangs off it along +z -->
                    <body name="wam_hand" pos="0 0 0.06" gravcomp="1">
                      <site name="wam_flange" size="0.008" rgba="0 0 1 1"/>
                      <geom type="cylinder" size="0.045 0.04" pos="0 0 0.04" rgba="0.25 0.25 0.25 1" mass="0.9"/>
                      <site name="wam_ee" pos="0 0 0.14" size="0.008" rgba="1 0 0 1"/>
                      <!-- F1, F2 side by side at y = +0.025, F3 opposite at y = -0.025; flexion closes
                           the tips towards the tool axis -->
                      <body name="wam_f1" pos="0.025 0.025 0.08" gravcomp="1" childclass="bh_finger">
                        <joint name="wam_f1" axis="-1 0 0"/>
                        <geom/>
                      </body>
                      <body name="wam_f2" pos="-0.025 0.025 0.08" gravcomp="1" childclass="bh_finger">
                        <joint name="wam_f2" axis="-1 0 0"/>
                        <geom/>
                      </body>
                      <body name="wam_f3" pos="0 -0.025 0.08" gravcomp="1" childclass="bh_finger">
                        <joint name="wam_f3"/>
                        <geom/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="wam_j1" joint="wam_j1" class="wam" ctrlrange="-2.6 2.6"/>
    <position name="wam_j2" joint="wam_j2" class="wam" ctrlrange="-2.0 2.0"/>
    <position name="wam_j3" joint="wam_j3" class="wam" ctrlrange="-2.8 2.8"/>
    <position name="wam_j4" joint="wam_j4" class="wam" ctrlrange="-0.9 3.1"/>
    <position name="wam_j5" joint="wam_j5" class="wam_wrist" ctrlrange="-4.76 1.24"/>
    <position name="wam_j6" joint="wam_j6" class="wam_wrist" ctrlrange="-1.6 1.6"/>
    <position name="wam_j7" joint="wam_j7" class="wam_wrist" ctrlrange="-3.0 3.0"/>
    <position name="wam_f1" joint="wam_f1" class="bh_finger"/>
    <position name="wam_f2" joint="wam_f2" class="bh_finger"/>
    <position name="wam_f3" joint="wam_f3" class="bh_finger"/>
  </actuator>
</mujoco>
