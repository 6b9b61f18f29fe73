<!-- The KUKA LBR iiwa 14 R820 with position actuators, written by scripts/make_mjcf_models.py from urdf/iiwa14.urdf. -->
<mujoco model="iiwa14_position">
  <compiler angle="radian" autolimits="true"/>
  <option integrator="implicitfast"/>
  <default>
    <default class="iiwa">
      <general gaintype="fixed" biastype="affine" gainprm="2000" biasprm="0 -2000 -200"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0" quat="1 0 0 0">
      <inertial mass="5" pos="-0.1 0 0.07" quat="0.7071067812 0 0 0.7071067812" diaginertia="0.06 0.05 0.03"/>
      <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
      <body name="link1" pos="0 0 0.1575" quat="1 0 0 0">
        <inertial mass="5.76" pos="0 -0.03 0.12" quat="1 0 0 0" diaginertia="0.0333 0.033 0.0123"/>
        <joint name="joint1" axis="0 0 1" range="-2.96706 2.96706"/>
        <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
        <body name="link2" pos="0 0 0.2025" quat="1 0 0 0">
          <inertial mass="6.35" pos="-0.0003 0.042 0.059" quat="0.7071067812 0.7071067812 0 0" diaginertia="0.0305 0.0304 0.011"/>
          <joint name="joint2" axis="0 1 0" range="-2.0944 2.0944"/>
          <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
          <body name="link3" pos="0 0 0.2045" quat="1 0 0 0">
            <inertial mass="3.5" pos="0 0.03 0.13" quat="1 0 0 0" diaginertia="0.025 0.0238 0.0076"/>
            <joint name="joint3" axis="0 0 1" range="-2.96706 2.96706"/>
            <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
            <body name="link4" pos="0 0 0.2155" quat="1 0 0 0">
              <inertial mass="3.5" pos="0 -0.034 0.067" quat="0.7071067812 0.7071067812 0 0" diaginertia="0.017 0.0164 0.006"/>
              <joint name="joint4" axis="0 -1 0" range="-2.0944 2.0944"/>
              <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
              <body name="link5" pos="0 0 0.1845" quat="1 0 0 0">
                <inertial mass="3.5" pos="-0.0001 -0.021 0.076" quat="1 0 0 0" diaginertia="0.01 0.0087 0.00449"/>
                <joint name="joint5" axis="0 0 1" range="-2.96706 2.96706"/>
                <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
                <body name="link6" pos="0 0 0.2155" quat="1 0 0 0">
                  <inertial mass="1.8" pos="0 0.0004 0.0006" quat="0.7071067812 0.7071067812 0 0" diaginertia="0.0049 0.0047 0.0036"/>
                  <joint name="joint6" axis="0 1 0" range="-2.0944 2.0944"/>
                  <geom type="sphere" size="0.06" contype="0" conaffinity="0" mass="0" rgba="1 0.42 0.04 1"/>
                  <body name="link7" pos="0 0 0.081" quat="1 0 0 0">
                    <inertial mass="1.2" pos="0 0 0.02" quat="1 0 0 0" diaginertia="0.001 0.001 0.001"/>
                    <joint name="joint7" axis="0 0 1" range="-3.05433 3.05433"/>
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
    <general name="actuator1" class="iiwa" joint="joint1" ctrlrange="-2.96706 2.96706"/>
    <general name="actuator2" class="iiwa" joint="joint2" ctrlrange="-2.0944 2.0944"/>
    <general name="actuator3" class="iiwa" joint="joint3" ctrlrange="-2.96706 2.96706"/>
    <general name="actuator4" class="iiwa" joint="joint4" ctrlrange="-2.0944 2.0944"/>
    <general name="actuator5" class="iiwa" joint="joint5" ctrlrange="-2.96706 2.96706"/>
    <general name="actuator6" class="iiwa" joint="joint6" ctrlrange="-2.0944 2.0944"/>
    <general name="actuator7" class="iiwa" joint="joint7" ctrlrange="-3.05433 3.05433"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0.5 0 -1.2 0 0.9 0" ctrl="0 0.5 0 -1.2 0 0.9 0"/>
  </keyframe>
</mujoco>
