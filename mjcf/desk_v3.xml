<!--
  pemj desk v3: the v3 world with no robot in it. This file repeats scene_v3.xml's world exactly (its custom
  numerics, option, statistic, visual settings, assets, lights, desk, margin and every object) and leaves out
  only scene_v3.xml's <include file="gantry.xml"/>, so that bodies other than the gantry can be placed in the
  same world (scene_v3_arm3.xml, scene_v3_arm7.xml include this file and a robot file) while scene_v3.xml
  itself stays byte-unchanged: its scene hash identifies the committed results made with the gantry. An
  include cannot take the gantry out of scene_v3.xml, hence the copy; a change to the world must be made in
  both files (tests/test_bodies.py checks that they agree).
  The camera numerics below apply to whatever body carries the camera `down`: pemj.sim.apply_camera_geometry
  puts the camera 600 mm above the desk plane z = 0 (with the robot at qpos0) and gives it a 53 deg field of view.
-->
<mujoco model="pemj_desk_v3">
  <custom>
    <numeric name="camera_height_mm" data="600"/>
    <numeric name="camera_fovy_deg" data="53"/>
  </custom>

  <option>
    <flag contact="disable"/>
  </option>

  <statistic center="0.3925 0.3925 0.15" extent="1.0"/>

  <visual>
    <global offwidth="256" offheight="256"/>
    <quality shadowsize="0" offsamples="0" numslices="16" numstacks="8" numquads="1"/>
    <headlight active="0" ambient="0 0 0" diffuse="0 0 0" specular="0 0 0"/>
    <map znear="0.02" zfar="5"/>
  </visual>

  <asset>
    <texture name="desk" type="2d" file="assets/desk.png"/>
    <texture name="notebook" type="2d" file="assets/notebook.png"/>
    <texture name="checker" type="2d" builtin="checker" width="64" height="64"
             rgb1="0.15 0.15 0.15" rgb2="0.85 0.85 0.85"/>
    <material name="desk" texture="desk" texrepeat="1 1" texuniform="false" specular="0" shininess="0"/>
    <material name="notebook" texture="notebook" texrepeat="1 1" texuniform="false" specular="0"/>
    <material name="checker" texture="checker" texrepeat="2 2" texuniform="false" specular="0"/>
    <material name="terracotta" rgba="0.50 0.50 0.50 1" specular="0"/>
    <material name="leaf" rgba="0.22 0.22 0.22 1" specular="0"/>
    <material name="white" rgba="0.92 0.92 0.92 1" specular="0"/>
    <material name="black" rgba="0.08 0.08 0.08 1" specular="0"/>
    <material name="steel" rgba="0.68 0.68 0.68 1" specular="0.3"/>
    <material name="dark" rgba="0.30 0.30 0.30 1" specular="0"/>
    <material name="light" rgba="0.78 0.78 0.78 1" specular="0"/>
    <material name="mid" rgba="0.58 0.58 0.58 1" specular="0"/>
    <material name="wood" rgba="0.42 0.42 0.42 1" specular="0"/>
    <material name="desk_margin" texture="desk" texrepeat="3 3" texuniform="false" specular="0" shininess="0"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" castshadow="false" pos="0.3 0.2 2" dir="-0.2 -0.1 -1"
           diffuse="0.75 0.75 0.75" ambient="0.30 0.30 0.30" specular="0.1 0.1 0.1"/>
    <light name="fill" directional="true" castshadow="false" pos="0.5 0.8 2" dir="0.3 0.4 -1"
           diffuse="0.25 0.25 0.25" specular="0 0 0"/>

    <geom name="desk" type="box" pos="0.3925 0.3925 -0.0005" size="0.6 0.6 0.0005" material="desk"
          contype="0" conaffinity="0"/>
    <geom name="desk_margin" type="box" pos="0.3925 0.3925 -0.0015" size="1.0 1.0 0.0005" material="desk_margin"
          contype="0" conaffinity="0"/>

    <body name="plant" pos="0.14 0.62 0">
      <geom name="plant_pot" type="cylinder" pos="0 0 0.045" size="0.06 0.045" material="terracotta"/>
      <geom name="plant_soil" type="cylinder" pos="0 0 0.091" size="0.054 0.002" material="black"/>
      <geom name="plant_leaf_a" type="ellipsoid" pos="0.03 0.01 0.12" size="0.05 0.018 0.008" euler="0 10 20" material="leaf"/>
      <geom name="plant_leaf_b" type="ellipsoid" pos="-0.02 0.03 0.125" size="0.045 0.016 0.008" euler="0 -10 120" material="leaf"/>
      <geom name="plant_leaf_c" type="ellipsoid" pos="-0.01 -0.035 0.13" size="0.05 0.017 0.008" euler="0 12 250" material="leaf"/>
      <geom name="plant_stem" type="cylinder" pos="0 0 0.11" size="0.005 0.02" material="leaf"/>
    </body>

    <body name="mug" pos="0.63 0.14 0">
      <geom name="mug_body" type="cylinder" pos="0 0 0.0475" size="0.04 0.0475" material="white"/>
      <geom name="mug_coffee" type="cylinder" pos="0 0 0.0955" size="0.034 0.001" material="black"/>
      <geom name="mug_handle" type="capsule" fromto="0.04 0 0.075 0.062 0 0.05" size="0.007" material="white"/>
      <geom name="mug_handle_low" type="capsule" fromto="0.062 0 0.05 0.04 0 0.025" size="0.007" material="white"/>
    </body>

    <body name="book" pos="0.40 0.40 0" euler="0 0 20">
      <geom name="book_block" type="box" pos="0 0 0.012" size="0.06 0.085 0.012" material="dark"/>
      <geom name="book_cover" type="box" pos="0 0 0.0245" size="0.057 0.081 0.0005" material="notebook"/>
    </body>

    <body name="screwdriver" pos="0.20 0.27 0" euler="0 0 -35">
      <geom name="screwdriver_handle" type="capsule" fromto="-0.06 0 0.016 0.0 0 0.016" size="0.016" material="black"/>
      <geom name="screwdriver_shaft" type="cylinder" fromto="0.0 0 0.016 0.11 0 0.016" size="0.004" material="steel"/>
    </body>

    <body name="hammer" pos="0.70 0.56 0" euler="0 0 70">
      <geom name="hammer_handle" type="capsule" fromto="-0.13 0 0.014 0.09 0 0.014" size="0.014" material="wood"/>
      <geom name="hammer_head" type="box" pos="0.1 0 0.018" size="0.016 0.055 0.018" material="steel"/>
    </body>

    <body name="tape" pos="0.50 0.74 0">
      <geom name="tape_roll" type="cylinder" pos="0 0 0.025" size="0.05 0.025" material="light"/>
      <geom name="tape_core" type="cylinder" pos="0 0 0.0255" size="0.03 0.0255" material="black"/>
    </body>

    <body name="apple" pos="0.33 0.07 0">
      <geom name="apple_fruit" type="sphere" pos="0 0 0.04" size="0.04" material="mid"/>
      <geom name="apple_stalk" type="cylinder" pos="0 0 0.083" size="0.003 0.006" material="black"/>
    </body>

    <body name="stapler" pos="0.77 0.30 0" euler="0 0 100">
      <geom name="stapler_base" type="box" pos="0 0 0.006" size="0.08 0.02 0.006" material="dark"/>
      <geom name="stapler_arm" type="capsule" fromto="-0.075 0 0.03 0.07 0 0.024" size="0.014" material="black"/>
    </body>

    <body name="phone" pos="0.07 0.40 0" euler="0 0 -8">
      <geom name="phone_case" type="box" pos="0 0 0.004" size="0.036 0.073 0.004" material="black"/>
      <geom name="phone_screen" type="box" pos="0 0 0.0082" size="0.031 0.064 0.0002" material="dark"/>
    </body>

    <body name="tin" pos="0.46 0.22 0">
      <geom name="tin_can" type="cylinder" pos="0 0 0.055" size="0.035 0.055" material="steel"/>
      <geom name="tin_lid" type="cylinder" pos="0 0 0.1105" size="0.03 0.0005" material="light"/>
    </body>

    <body name="pencil" pos="0.58 0.43 0" euler="0 0 55">
      <geom name="pencil_body" type="cylinder" fromto="-0.08 0 0.004 0.08 0 0.004" size="0.004" material="light"/>
      <geom name="pencil_tip" type="capsule" fromto="0.08 0 0.004 0.09 0 0.004" size="0.002" material="black"/>
    </body>

    <body name="ruler" pos="0.30 0.80 0" euler="0 0 -5">
      <geom name="ruler_bar" type="box" pos="0 0 0.0015" size="0.15 0.015 0.0015" material="white"/>
    </body>

    <body name="cube" pos="0.80 0.80 0" euler="0 0 30">
      <geom name="cube_block" type="box" pos="0 0 0.03" size="0.03 0.03 0.03" material="checker"/>
    </body>

    <body name="paper" pos="0.10 0.08 0" euler="0 0 12">
      <geom name="paper_sheet" type="box" pos="0 0 0.0004" size="0.074 0.105 0.0004" material="notebook"/>
    </body>

    <body name="bowl" pos="0.78 0.04 0">
      <geom name="bowl_shell" type="ellipsoid" pos="0 0 0.02" size="0.07 0.07 0.035" material="mid"/>
      <geom name="bowl_inside" type="ellipsoid" pos="0 0 0.032" size="0.06 0.06 0.025" material="dark"/>
    </body>

    <body name="lamp" pos="0.05 0.82 0">
      <geom name="lamp_base" type="cylinder" pos="0 0 0.01" size="0.07 0.01" material="black"/>
      <geom name="lamp_post" type="cylinder" pos="0 0 0.07" size="0.008 0.05" material="steel"/>
      <geom name="lamp_shade" type="sphere" pos="0 0 0.14" size="0.045" material="white"/>
    </body>

    <body name="eraser" pos="0.28 0.55 0" euler="0 0 40">
      <geom name="eraser_block" type="box" pos="0 0 0.006" size="0.025 0.012 0.006" material="white"/>
    </body>

    <body name="coaster" pos="0.52 0.57 0">
      <geom name="coaster_disc" type="cylinder" pos="0 0 0.002" size="0.045 0.002" material="light"/>
      <geom name="coaster_ring" type="cylinder" pos="0 0 0.0042" size="0.03 0.0002" material="mid"/>
    </body>

    <body name="battery" pos="0.25 0.42 0" euler="0 0 75">
      <geom name="battery_cell" type="capsule" fromto="-0.022 0 0.007 0.022 0 0.007" size="0.007" material="dark"/>
    </body>
  </worldbody>
</mujoco>
