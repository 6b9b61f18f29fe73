<!-- The KUKA LBR iiwa 14 R820 with motor actuators, written by scripts/make_mjcf_models.py from urdf/iiwa14.urdf. -->
<mujoco model="iiwa14_motor">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="iiwa">
      <motor gear="100"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0" quat="1 0 0 0">
      <inertial mass="5" pos="-0.1 0 0.07" quat="0.7071067812 0 0 0.7071067812" diaginertia="0.06 0.05 0.03"/>
      <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
      <body name="link1" pos="0 0 0.1575" quat="1 0 0 0">
        <inertial mass="5.76" pos="0 -0.03 0.12" quat="1 0 0 0" diaginertia="0.0333 0.033 0.0123"/>
        <joint name="iiwa_joint_1" axis="0 0 1" range="-2.96706 2.96706"/>
        <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
        <body name="link2" pos="0 0 0.2025" quat="1 0 0 0">
          <inertial mass="6.35" pos="-0.0003 0.042 0.059" quat="0.7071067812 0.7071067812 0 0" diaginertia="0.0305 0.0304 0.011"/>
          <joint name="iiwa_joint_2" axis="0 1 0" range="-2.0944 2.0944"/>
          <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
          <body name="link3" pos="0 0 0.2045" quat="1 0 0 0">
            <inertial mass="3.5" pos="0 0.03 0.13" quat="1 0 0 0" diaginertia="0.025 0.0238 0.0076"/>
            <joint name="iiwa_joint_3" axis="0 0 1" range="-2.96706 2.96706"/>
            <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
            <body name="link4" pos="0 0 0.2155" quat="1 0 0 0">
              <inertial mass="3.5" pos="0 -0.034 0.067" quat="0.7071067812 0.7071067812 0 0" diaginertia="0.017 0.0164 0.006"/>
              <joint name="iiwa_joint_4" axis="0 -1 0" range="-2.0944 2.0944"/>
              <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
              <body name="link5" pos="0 0 0.1845" quat="1 0 0 0">
                <inertial mass="3.5" pos="-0.0001 -0.021 0.076" quat="1 0 0 0" diaginertia="0.01 0.0087 0.00449"/>
                <joint name="iiwa_joint_5" axis="0 0 1" range="-2.96706 2.96706"/>
                <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
                <body name="link6" pos="0 0 0.2155" quat="1 0 0 0">
                  <inertial mass="1.8" pos="0 0.0004 0.0006" quat="0.7071067812 0.7071067812 0 0" diaginertia="0.0049 0.0047 0.0036"/>
                  <joint name="iiwa_joint_6" axis="0 1 0" range="-2.0944 2.0944"/>
                  <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
                  <body name="link7" pos="0 0 0.081" quat="1 0 0 0">
                    <inertial mass="1.2" pos="0 0 0.02" quat="1 0 0 0" diaginertia="0.001 0.001 0.001"/>
                    <joint name="iiwa_joint_7" axis="0 0 1" range="-3.05433 3.05433"/>
                    <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
                    <site name="attachment_site" pos="0 0 0.045" quat="1 0 0 0"/>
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
    <motor name="motor1" class="iiwa" joint="iiwa_joint_1" ctrlrange="-3.2 3.2"/>
    <motor name="motor2" class="iiwa" joint="iiwa_joint_2" ctrlrange="-3.2 3.2"/>
    <motor name="motor3" class="iiwa" joint="iiwa_joint_3" ctrlrange="-1.76 1.76"/>
    <motor name="motor4" class="iiwa" joint="iiwa_joint_4" ctrlrange="-1.76 1.76"/>
    <motor name="motor5" class="iiwa" joint="iiwa_joint_5" ctrlrange="-1.1 1.1"/>
    <motor name="motor6" class="iiwa" joint="iiwa_joint_6" ctrlrange="-0.4 0.4"/>
    <motor name="motor7" class="iiwa" joint="iiwa_joint_7" ctrlrange="-0.4 0.4"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.5 0 -1.2 0 0.9 0"/>
  </keyframe>
</mujoco>
