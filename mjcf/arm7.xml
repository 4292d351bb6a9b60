<!--
  pemj arm7: explauto's simple_arm (the classic redundant case) as a MuJoCo body: a planar arm with
  7 revolute joints carrying the camera `down` over the v3 desk from a base beside it, so that many
  commands give the same view (scene_v3_arm7.xml = desk_v3.xml + this file; docs/bodies.md).

  From explauto (flowersteam/explauto, explauto/environment/simple_arm: the 7-joint configurations, and
  simple_arm.lengths()): every joint limited to +-60 deg (m_mins = -pi/3, m_maxs = pi/3), link lengths in the
  fixed ratio length_ratio = 3 (each link a third of the one before it, l_i proportional to 3^-(i-1)), the
  end effector at the tip of link 7, all joint angles 0 = the straight arm. Here the arm is scaled to a total
  length of 0.42627 m: l7 = 0.39 mm and l_i = 0.39 mm x 3^(7-i), i.e.
    L1..L7 = 0.28431, 0.09477, 0.03159, 0.01053, 0.00351, 0.00117, 0.00039 m (729 : 243 : 81 : 27 : 9 : 3 : 1).
  The scale is the largest (to 0.01 mm of l7) whose whole motor range keeps the point under the camera
  inside the gantry's camera square [0, 0.785] m x [0, 0.785] m by >= 3 mm; explauto's reach is a thick
  crescent about 1.8 total lengths wide, so the width of the square sets the scale.

  Units: metres, kilograms, seconds, newtons. Angles: joint ranges and body yaws in degrees (compiler
  angle="degree", which the desk's object orientations need too, since an included file shares one compiler);
  ctrlrange in radians, because MuJoCo compares it with qpos and does not convert it.
  Frames: all hinges turn about the world z axis, so the links move in the horizontal plane z = 0.62 m and
  gravity loads only the bearings. The base (joint 1) stands at (0.3925, -0.044) m, on the desk's front
  strip 44 mm outside the square, midway along it, and the straight arm points along world +y (base yaw
  90 deg): the crescent is symmetric about x = 0.3925 m. Each link points along its body's +x. The camera
  hangs 20 mm under the tip of link 7, at z = 0.600 m (the v3 world's camera_height_mm, which
  pemj.sim.apply_camera_geometry applies by the same shift), looking straight down (-z), turned -90 deg
  about z so that at rest (qpos = 0, command 0.5 on every axis) its image is oriented as the gantry's
  (right = world +x, up = world +y); its heading (the world angle of the image's right edge) is the sum of
  the joint angles, -420..+420 deg over the motor range: every heading, many times over.
  Forward kinematics over the whole ctrlrange box (2^7 corners, 200,000 uniform samples, and a local
  maximisation of each bound): the point under the camera stays within x 0.0043..0.7807 m, y 0.0036..0.3823 m;
  it reaches about 18 % of the square's 5 mm cells (17.8 % hit by 5.2 million uniform samples).
  Hard stops (joint range) +-61 deg, 1 deg outside the usable range, never touched in normal moves.

  Masses (geoms, group 1, no contacts; MuJoCo computes the bodies' inertias from them), as for arm3.xml:
  each link a 40 x 40 mm bar of 1.0 kg/m, the same 0.4 kg gearmotor at joints 2..7 (joint 1's on the
  column), a 0.15 kg camera, and the gearmotor's reflected rotor inertia on every joint, armature
  0.05 kg m^2 (rotor 5e-6 kg m^2 through a 100:1 gear). The armature dominates the inertia of the short
  distal joints and keeps them from being dragged by the proximal ones (coupled overshoot below 0.5 deg).

  Drive: each joint a position servo, torque = clip(kp (target - q), +-F), plus the joint's viscous damping
  -b dq, tuned like the gantry's axes (mjcf/README.md):
    effective inertia I = the largest diagonal entry M_ii of the joint-space inertia (armature included)
      over the ctrlrange box (mj_fullM at the 128 corners and 20,000 samples), rounded up:
      M_11 0.337..0.477 -> I1 0.478; M_22 0.0767..0.0885 -> I2 0.0886; M_33 0.0532..0.0541 -> I3 0.0542;
      I4..I7 = 0.0511, 0.0507, 0.0505, 0.0503 kg m^2 (M_44..M_77 0.0510, 0.0506, 0.0504, 0.0502);
    natural frequency w = 40 rad/s (the gantry's): kp = I w^2, b = 2 I w (zeta = 1 at the largest inertia,
      at most 1.19 elsewhere);
      kp = 764.8, 141.76, 86.72, 81.76, 81.12, 80.8, 80.48 N m/rad;
      b = 38.24, 7.088, 4.336, 4.088, 4.056, 4.04, 4.024 N m s/rad;
    torque limit F = v b with the saturated speed v = span x (0.4 m/s / 0.785 m) = 120 deg x 0.5096 /s
      = 1.0672 rad/s on every joint, so that a full-span move cruises for as long as a full-travel move of
      the gantry (1.96 s): F = 40.81, 7.564, 4.627, 4.363, 4.329, 4.312, 4.294 N m.
  Measured (tests/test_bodies.py): the worst of 50 random steps from rest settles (0.5 deg, 5 deg/s) in about
  the gantry's time for its 0 -> 750 mm move (docs/bodies.md has the numbers).
-->
<mujoco model="arm7">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" integrator="Euler"/>

  <default>
    <default class="arm7">
      <geom contype="0" conaffinity="0" group="1" rgba="0.55 0.55 0.58 1"/>
      <joint type="hinge" axis="0 0 1" armature="0.05" range="-61 61"/>
    </default>
  </default>

  <worldbody>
    <geom name="arm7_column" class="arm7" type="cylinder" fromto="0.3925 -0.044 0 0.3925 -0.044 0.58" size="0.04"/>
    <body name="arm7_link1" childclass="arm7" pos="0.3925 -0.044 0.62" euler="0 0 90">
      <joint name="j1" damping="38.24"/>
      <geom name="arm7_bar1" type="box" pos="0.142155 0 0" size="0.142155 0.02 0.02" mass="0.28431"/>
      <body name="arm7_link2" pos="0.28431 0 0">
        <joint name="j2" damping="7.088"/>
        <geom name="arm7_motor2" type="cylinder" size="0.03 0.03" mass="0.4"/>
        <geom name="arm7_bar2" type="box" pos="0.047385 0 0" size="0.047385 0.02 0.02" mass="0.09477"/>
        <body name="arm7_link3" pos="0.09477 0 0">
          <joint name="j3" damping="4.336"/>
          <geom name="arm7_motor3" type="cylinder" size="0.03 0.03" mass="0.4"/>
          <geom name="arm7_bar3" type="box" pos="0.015795 0 0" size="0.015795 0.02 0.02" mass="0.03159"/>
          <body name="arm7_link4" pos="0.03159 0 0">
            <joint name="j4" damping="4.088"/>
            <geom name="arm7_motor4" type="cylinder" size="0.03 0.03" mass="0.4"/>
            <geom name="arm7_bar4" type="box" pos="0.005265 0 0" size="0.005265 0.02 0.02" mass="0.01053"/>
            <body name="arm7_link5" pos="0.01053 0 0">
              <joint name="j5" damping="4.056"/>
              <geom name="arm7_motor5" type="cylinder" size="0.03 0.03" mass="0.4"/>
              <geom name="arm7_bar5" type="box" pos="0.001755 0 0" size="0.001755 0.02 0.02" mass="0.00351"/>
              <body name="arm7_link6" pos="0.00351 0 0">
                <joint name="j6" damping="4.04"/>
                <geom name="arm7_motor6" type="cylinder" size="0.03 0.03" mass="0.4"/>
                <geom name="arm7_bar6" type="box" pos="0.000585 0 0" size="0.000585 0.02 0.02" mass="0.00117"/>
                <body name="arm7_link7" pos="0.00117 0 0">
                  <joint name="j7" damping="4.024"/>
                  <geom name="arm7_motor7" type="cylinder" size="0.03 0.03" mass="0.4"/>
                  <geom name="arm7_bar7" type="box" pos="0.000195 0 0" size="0.000195 0.02 0.02" mass="0.00039"/>
                  <geom name="arm7_camera_box" type="box" pos="0.00039 0 -0.02" size="0.02 0.02 0.02" mass="0.15"/>
                  <camera name="down" pos="0.00039 0 -0.02" euler="0 0 -90" fovy="53" mode="fixed"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- ctrlrange in rad: +-60 deg = +-pi/3 on every joint -->
    <position name="j1" joint="j1" kp="764.8" ctrlrange="-1.047198 1.047198" forcerange="-40.81 40.81"/>
    <position name="j2" joint="j2" kp="141.76" ctrlrange="-1.047198 1.047198" forcerange="-7.564 7.564"/>
    <position name="j3" joint="j3" kp="86.72" ctrlrange="-1.047198 1.047198" forcerange="-4.627 4.627"/>
    <position name="j4" joint="j4" kp="81.76" ctrlrange="-1.047198 1.047198" forcerange="-4.363 4.363"/>
    <position name="j5" joint="j5" kp="81.12" ctrlrange="-1.047198 1.047198" forcerange="-4.329 4.329"/>
    <position name="j6" joint="j6" kp="80.8" ctrlrange="-1.047198 1.047198" forcerange="-4.312 4.312"/>
    <position name="j7" joint="j7" kp="80.48" ctrlrange="-1.047198 1.047198" forcerange="-4.294 4.294"/>
  </actuator>

  <sensor>
    <jointpos name="j1_pos" joint="j1"/>
    <jointpos name="j2_pos" joint="j2"/>
    <jointpos name="j3_pos" joint="j3"/>
    <jointpos name="j4_pos" joint="j4"/>
    <jointpos name="j5_pos" joint="j5"/>
    <jointpos name="j6_pos" joint="j6"/>
    <jointpos name="j7_pos" joint="j7"/>
    <jointvel name="j1_vel" joint="j1"/>
    <jointvel name="j2_vel" joint="j2"/>
    <jointvel name="j3_vel" joint="j3"/>
    <jointvel name="j4_vel" joint="j4"/>
    <jointvel name="j5_vel" joint="j5"/>
    <jointvel name="j6_vel" joint="j6"/>
    <jointvel name="j7_vel" joint="j7"/>
  </sensor>
</mujoco>
