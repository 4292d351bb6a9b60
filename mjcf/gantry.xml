<!--
  pemj gantry: a 2-axis Cartesian gantry carrying a camera that looks straight down.

  Units: metres, kilograms, seconds, newtons. The joint value is the carriage position; joint
  value 0 puts the camera above world (0, 0). The desk surface is the plane z = 0 (scene.xml).
  Both axes are tuned to the same critically damped second-order servo (see mjcf/README.md):
    effective mass m (x: bridge 3.0 kg + carriage 1.0 kg; y: carriage 1.0 kg),
    natural frequency w = 40 rad/s:  kp = m w^2,  damping b = 2 m w  (zeta = 1, no overshoot),
    drive force limit F = 0.4 m/s * b (speed limit of a saturated drive, F / b = 0.4 m/s).
  Travel: 0 .. 0.785 m on both axes (the authors' 5 mm scan grid, OC 1.1); the hard stops
  (joint range) sit 5 mm outside it so that they never touch during normal moves.
-->
<mujoco model="gantry">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" integrator="Euler"/>

  <default>
    <default class="gantry">
      <geom contype="0" conaffinity="0" group="1" rgba="0.55 0.55 0.58 1"/>
    </default>
  </default>

  <worldbody>
    <geom name="rail_left" class="gantry" type="box" pos="0.3925 -0.16 0.42" size="0.5 0.02 0.02"/>
    <geom name="rail_right" class="gantry" type="box" pos="0.3925 0.945 0.42" size="0.5 0.02 0.02"/>
    <body name="x_carriage" pos="0 0 0.42">
      <inertial pos="0 0.3925 0" mass="3.0" diaginertia="0.16 0.01 0.16"/>
      <joint name="x" type="slide" axis="1 0 0" range="-0.005 0.790" damping="320"/>
      <geom name="bridge" class="gantry" type="box" pos="0 0.3925 0.03" size="0.025 0.56 0.02"/>
      <body name="y_carriage" pos="0 0 0">
        <inertial pos="0 0 -0.04" mass="1.0" diaginertia="0.002 0.002 0.002"/>
        <joint name="y" type="slide" axis="0 1 0" range="-0.005 0.790" damping="80"/>
        <geom name="carriage" class="gantry" type="box" pos="0 0 -0.04" size="0.04 0.04 0.04"/>
        <camera name="down" pos="0 0 -0.12" fovy="40" mode="fixed"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="x" joint="x" kp="6400" ctrlrange="0 0.785" forcerange="-128 128"/>
    <position name="y" joint="y" kp="1600" ctrlrange="0 0.785" forcerange="-32 32"/>
  </actuator>

  <sensor>
    <jointpos name="x_pos" joint="x"/>
    <jointpos name="y_pos" joint="y"/>
    <jointvel name="x_vel" joint="x"/>
    <jointvel name="y_vel" joint="y"/>
  </sensor>
</mujoco>
