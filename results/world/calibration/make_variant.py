"""Write a camera-geometry variant of mjcf/scene.xml for the calibration sweep (docs/world.md).

    python results/world/calibration/make_variant.py OUT_DIR HEIGHT_MM FOVY_DEG [DESK_HALF_M]

OUT_DIR gets scene.xml (scene.xml's desk and objects, the camera from the custom numerics, the desk
plane DESK_HALF_M on each side of its centre, default 1.0, so that a wide view never leaves it),
gantry.xml and the textures.
"""

import shutil
import sys
from pathlib import Path

mjcf = Path(__file__).resolve().parents[3] / "mjcf"
out, height, fovy = Path(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
desk_half = float(sys.argv[4]) if len(sys.argv) > 4 else 1.0
out.mkdir(parents=True, exist_ok=True)
shutil.copy(mjcf / "gantry.xml", out / "gantry.xml")
shutil.copytree(mjcf / "assets", out / "assets", dirs_exist_ok=True)
scene = (mjcf / "scene.xml").read_text()
scene = scene.replace("<statistic", f'<custom>\n    <numeric name="camera_height_mm" data="{height}"/>\n'
                                    f'    <numeric name="camera_fovy_deg" data="{fovy}"/>\n  </custom>\n\n  <statistic')
scene = scene.replace('size="0.6 0.6 0.01" material="desk"', f'size="{desk_half} {desk_half} 0.01" material="desk"')
(out / "scene.xml").write_text(scene)
print(out / "scene.xml")
