<!-- The two-link arm of Oh (1994), Table 4.1, in a vertical plane.
     x forward, z up; both joints turn about -y, so a positive angle lifts the link.
     theta1 is measured from the horizontal, theta2 relative to link 1.
     Link inertias about their COM are m l^2 / 12 (uniform rods); the payload is a
     point mass at the tip of link 2 whose mass is set per run (vsc_robot.models).
     No damping, friction, limits or actuator clamps: the thesis' plant. -->
<mujoco model="two_link">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="1e-4" gravity="0 0 -9.81" integrator="Euler"/>
  <visual><global offwidth="800" offheight="600"/></visual>
  <worldbody>
    <light pos="0 -2 2" dir="0 1 -1"/>
    <body name="link1" pos="0 0 0">
      <joint name="joint1" type="hinge" axis="0 -1 0"/>
      <!-- 12.3 * 0.36^2 / 12 -->
      <inertial pos="0.18 0 0" mass="12.3" diaginertia="0.13284 0.13284 0.13284"/>
      <geom type="capsule" fromto="0 0 0 0.36 0 0" size="0.02" contype="0" conaffinity="0" mass="0" rgba="0.3 0.5 0.8 1"/>
      <body name="link2" pos="0.36 0 0">
        <joint name="joint2" type="hinge" axis="0 -1 0"/>
        <!-- 10.9 * 0.25^2 / 12 -->
        <inertial pos="0.125 0 0" mass="10.9" diaginertia="0.056770833333333333 0.056770833333333333 0.056770833333333333"/>
        <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.015" contype="0" conaffinity="0" mass="0" rgba="0.8 0.5 0.3 1"/>
        <body name="payload" pos="0.25 0 0">
          <inertial pos="0 0 0" mass="1.2" diaginertia="0 0 0"/>
          <site name="tool" pos="0 0 0" size="0.01"/>
          <geom type="sphere" size="0.03" contype="0" conaffinity="0" mass="0" rgba="0.9 0.2 0.2 1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="tau1" joint="joint1"/>
    <motor name="tau2" joint="joint2"/>
  </actuator>
</mujoco>
