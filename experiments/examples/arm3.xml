<!--
  A 3-link arm of your own (an example): base yaw, shoulder and elbow pitch, 0.25 m links, the
  end-effector site "tip", one position servo per joint, contacts off. Any MJCF works the same way:
  name its hinge joints, their position actuators and the end-effector site in the config's [robot]
  table (experiments/examples/my_arm.toml).
-->
<mujoco model="arm3">
  <option timestep="0.002"><flag contact="disable"/></option>
  <worldbody>
    <site name="base" pos="0 0 0"/>
    <body name="link1" pos="0 0 0.1">
      <joint name="yaw" type="hinge" axis="0 0 1" range="-3 3"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.02" mass="1"/>
      <body name="link2" pos="0 0 0.1">
        <joint name="shoulder" type="hinge" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.02" mass="0.5"/>
        <body name="link3" pos="0.25 0 0">
          <joint name="elbow" type="hinge" axis="0 1 0" range="-2.5 2.5"/>
          <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.02" mass="0.3"/>
          <site name="tip" pos="0.25 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="yaw_servo" joint="yaw" kp="60" kv="4"/>
    <position name="shoulder_servo" joint="shoulder" kp="60" kv="4"/>
    <position name="elbow_servo" joint="elbow" kp="40" kv="3"/>
  </actuator>
</mujoco>
