<!--
  pemj scene v3 with arm3: the v3 world without the gantry (desk_v3.xml, a copy of scene_v3.xml's world)
  and the 3-joint planar arm arm3.xml, whose camera `down` looks at the desk from 600 mm with a 53 deg field
  of view, as the gantry's does in scene_v3.xml. docs/bodies.md gives the design; tests/test_bodies.py checks it.
-->
<mujoco model="pemj_desk_v3_arm3">
  <include file="desk_v3.xml"/>
  <include file="arm3.xml"/>
</mujoco>
