<!-- The Chapter 2 example plant of Oh (1994), (2.45)-(2.46): x1'' = a1 sin x1 + u.
     One hinge about -y (unit inertia about the hinge axis), a point-like bob below it:
     m g l = 0.4 N m at g = 9.81 m/s^2 (l = 0.1 m, m = 0.4 / 0.981 kg), so with x1 = 0
     hanging down x1'' = -0.4 sin x1 + u, i.e. a1 = -0.4 (vsc_robot.ch2 scales gravity
     for other a1). The bob's inertia about its COM is 1 - m l^2, so the hinge inertia is 1.
     A massless body named 'payload' marks the tip (the models.compose convention).
     No damping, friction, limits or actuator clamps. -->
<mujoco model="hinge">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="1e-4" gravity="0 0 -9.81" integrator="Euler"/>
  <visual><global offwidth="800" offheight="600"/></visual>
  <worldbody>
    <light pos="0 -2 2" dir="0 1 -1"/>
    <body name="link1" pos="0 0 0">
      <joint name="joint1" type="hinge" axis="0 -1 0"/>
      <!-- mass 0.4 / (9.81 * 0.1); inertia about the COM 1 - m * 0.1^2 -->
      <inertial pos="0 0 -0.1" mass="0.40774719673802244" diaginertia="0.9959225280326198 0.9959225280326198 0.9959225280326198"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.1" size="0.01" contype="0" conaffinity="0" mass="0" rgba="0.3 0.5 0.8 1"/>
      <body name="payload" pos="0 0 -0.1">
        <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>
        <site name="tool" pos="0 0 0" size="0.01"/>
        <geom type="sphere" size="0.02" contype="0" conaffinity="0" mass="0" rgba="0.9 0.2 0.2 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="tau1" joint="joint1"/>
  </actuator>
</mujoco>
