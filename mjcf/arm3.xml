<!--
  pemj arm3: a planar arm with 3 revolute joints carrying the camera `down` over the v3 desk from a base
  beside it (scene_v3_arm3.xml = desk_v3.xml + this file; docs/bodies.md gives the design and the checks).

  Units: metres, kilograms, seconds, newtons. Angles: joint ranges and body yaws are in degrees (compiler
  angle="degree", which the desk's object orientations need too, since an included file shares one compiler);
  ctrlrange is in radians, because MuJoCo compares it with qpos and does not convert it.
  Frames: all three hinges turn about the world z axis, so the links move in the horizontal plane z = 0.62 m
  and gravity loads only the bearings. Each link points along its body's +x; the body yaws put qpos = 0 in
  the middle of every joint's range (the rest pose, command 0.5 on every axis). The camera hangs 20 mm under
  the tip of link 3, at z = 0.600 m (the v3 world's camera_height_mm, which pemj.sim.apply_camera_geometry
  applies by the same shift), looking straight down (-z). The camera is turned -77.5 deg about z in link 3,
  so that at rest its image is oriented as the gantry's (image right = world +x, up = world +y); its heading
  (the world angle of the image's right edge; the gantry's is always 0) is q1 + q2 + q3, from -248.5 to
  +248.5 deg over the motor range: the view turns with the sum of the joint angles.

  Geometry (chosen by maximising the reached part of the gantry's camera square [0, 0.785] m x [0, 0.785] m
  with the whole motor box inside it by >= 3 mm; docs/bodies.md):
    base (joint 1) at (0.250, -0.240) m, 33 mm beyond the desk's front edge (y = -0.2075 m);
    links L1 = 0.675, L2 = 0.265, L3 = 0.155 m;
    usable range (= ctrlrange), about each body's zero: j1 +-15 deg (link 1 at 80.5..110.5 deg in the world),
    j2 +-56.5 deg (elbow at -167..-54 deg), j3 +-177 deg (camera link turning almost a full turn);
    hard stops (joint range) 1 deg outside, never touched in normal moves.
  Forward kinematics over the whole ctrlrange box (2^3 corners, 200,000 uniform samples, and a local
  maximisation of each bound): the point under the camera stays within x 0.0049..0.7814 m,
  y 0.0062..0.7730 m; it reaches 79.0 % of the square's 5 mm cells (inverse kinematics per cell, 2,000 headings).

  Masses (geoms, group 1, no contacts; MuJoCo computes the bodies' inertias from them): each link a
  40 x 40 mm bar of 1.0 kg/m (an aluminium tube with its cabling), the same 0.4 kg gearmotor at joints 2 and 3
  (joint 1's motor stands on the column), a 0.15 kg camera. Every joint also has the gearmotor's reflected
  rotor inertia, armature 0.05 kg m^2 (rotor 5e-6 kg m^2 through a 100:1 gear): it keeps each joint's inertia
  nearly constant and the joints nearly decoupled.

  Drive: each joint a position servo, torque = clip(kp (target - q), +-F), plus the joint's viscous damping
  -b dq (bearing friction and back-EMF), tuned like the gantry's axes (mjcf/README.md):
    effective inertia I = the largest diagonal entry M_ii of the joint-space inertia (armature included)
      over the ctrlrange box (mj_fullM at the 8 corners and 20,000 samples), rounded up:
      j1 M_11 0.516..1.074 -> I 1.08; j2 M_22 0.0923..0.1297 -> I 0.130; j3 M_33 0.0551 -> I 0.0552 kg m^2;
    natural frequency w = 40 rad/s (the gantry's): kp = I w^2, b = 2 I w, so zeta = 1 at the largest
      inertia and 1 < zeta <= sqrt(I / min M_ii) (1.45, 1.19, 1.00) elsewhere: no overshoot in the linear range;
      kp = 1728, 208, 88.32 N m/rad;  b = 86.4, 10.4, 4.416 N m s/rad;
    torque limit F = v b with the saturated speed v = span x (0.4 m/s / 0.785 m), so that a full-span move
      cruises for as long as a full-travel move of the gantry (1.96 s): spans 30, 113, 354 deg ->
      v = 0.2668, 1.005, 3.148 rad/s -> F = 23.05, 10.45, 13.90 N m.
  Measured (tests/test_bodies.py): the worst of 50 random steps from rest settles (0.5 deg, 5 deg/s) in about
  the gantry's time for its 0 -> 750 mm move (docs/bodies.md has the numbers).
-->
<mujoco model="arm3">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" integrator="Euler"/>

  <default>
    <default class="arm3">
      <geom contype="0" conaffinity="0" group="1" rgba="0.55 0.55 0.58 1"/>
      <joint type="hinge" axis="0 0 1" armature="0.05"/>
    </default>
  </default>

  <worldbody>
    <geom name="arm3_column" class="arm3" type="cylinder" fromto="0.25 -0.24 0 0.25 -0.24 0.58" size="0.04"/>
    <body name="arm3_link1" childclass="arm3" pos="0.25 -0.24 0.62" euler="0 0 95.5">
      <joint name="j1" range="-16 16" damping="86.4"/>
      <geom name="arm3_bar1" type="box" pos="0.3375 0 0" size="0.3375 0.02 0.02" mass="0.675"/>
      <body name="arm3_link2" pos="0.675 0 0" euler="0 0 -110.5">
        <joint name="j2" range="-57.5 57.5" damping="10.4"/>
        <geom name="arm3_motor2" type="cylinder" size="0.03 0.03" mass="0.4"/>
        <geom name="arm3_bar2" type="box" pos="0.1325 0 0" size="0.1325 0.02 0.02" mass="0.265"/>
        <body name="arm3_link3" pos="0.265 0 0" euler="0 0 92.5">
          <joint name="j3" range="-178 178" damping="4.416"/>
          <geom name="arm3_motor3" type="cylinder" size="0.03 0.03" mass="0.4"/>
          <geom name="arm3_bar3" type="box" pos="0.0775 0 0" size="0.0775 0.02 0.02" mass="0.155"/>
          <geom name="arm3_camera_box" type="box" pos="0.155 0 -0.02" size="0.02 0.02 0.02" mass="0.15"/>
          <camera name="down" pos="0.155 0 -0.02" euler="0 0 -77.5" fovy="53" mode="fixed"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- ctrlrange in rad: +-15, +-56.5, +-177 deg -->
    <position name="j1" joint="j1" kp="1728" ctrlrange="-0.261799 0.261799" forcerange="-23.05 23.05"/>
    <position name="j2" joint="j2" kp="208" ctrlrange="-0.986111 0.986111" forcerange="-10.45 10.45"/>
    <position name="j3" joint="j3" kp="88.32" ctrlrange="-3.089233 3.089233" forcerange="-13.90 13.90"/>
  </actuator>

  <sensor>
    <jointpos name="j1_pos" joint="j1"/>
    <jointpos name="j2_pos" joint="j2"/>
    <jointpos name="j3_pos" joint="j3"/>
    <jointvel name="j1_vel" joint="j1"/>
    <jointvel name="j2_vel" joint="j2"/>
    <jointvel name="j3_vel" joint="j3"/>
  </sensor>
</mujoco>
