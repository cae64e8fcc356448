<mujoco model="ddpg_ros cart and pole">
  <!-- ddpg_ros's own example robot: a cart pushed along a rail by one motor, with a pole free to
       swing on a hinge at its top, an accelerometer on the cart and a gyro at the pole's tip. 5 ms physics timestep; the
       task file acts every 4 of them. -->
  <option timestep="0.005" integrator="implicitfast"/>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.3 0.5 0.8 1"/>
  </default>

  <worldbody>
    <light pos="0 -1 3" dir="0 0.3 -1"/>
    <geom name="rail" type="capsule" fromto="-2.1 0 0 2.1 0 0" size="0.015" rgba="0.6 0.6 0.6 1"/>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-2 2" damping="0.3"/>
      <geom name="cart_box" type="box" size="0.12 0.08 0.05" mass="1"/>
      <site name="cart_centre"/>
      <body name="pole" pos="0 0 0.05">
        <joint name="hinge" type="hinge" axis="0 1 0" damping="0.005"/>
        <geom name="pole_rod" type="capsule" fromto="0 0 0 0 0 0.5" size="0.02" mass="0.15" rgba="0.9 0.5 0.2 1"/>
        <site name="pole_tip" pos="0 0 0.5"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="push" joint="slider" gear="15" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>

  <sensor>
    <accelerometer name="cart_accel" site="cart_centre"/>
    <gyro name="pole_gyro" site="pole_tip"/>
  </sensor>
</mujoco>
