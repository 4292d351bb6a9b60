<!--
  pemj wide-view scene, the default world: scene.xml's desk, objects and lights, seen by a camera
  that flies 600 mm above the desk with a 53 deg field of view, so that it sees a 598 mm square
  (76 % of the 785 mm travel) instead of scene.xml's 218 mm. The geometry was chosen by the
  offline learnability criteria of `pemj diagnose`, never by the experiments' outcomes
  (docs/world.md). scene.xml stays, unchanged, as the narrow-view and hard variant.
  The camera is mounted on a mast above the carriage and looks down past the robot's own parts
  (geom group 1, which pemj's camera does not draw). A wider plane of the same wood lies 1 mm
  below scene.xml's 1.2 m desk, so that the wide view never looks past the desk's edge.
-->
<mujoco model="pemj_desk_wide">
  <include file="scene.xml"/>

  <custom>
    <numeric name="camera_height_mm" data="600"/>
    <numeric name="camera_fovy_deg" data="53"/>
  </custom>

  <asset>
    <material name="desk_margin" texture="desk" texrepeat="3 3" texuniform="false" specular="0" shininess="0"/>
  </asset>

  <worldbody>
    <geom name="desk_margin" type="plane" pos="0.3925 0.3925 -0.001" size="1.0 1.0 0.01" material="desk_margin"
          contype="0" conaffinity="0"/>
  </worldbody>
</mujoco>
