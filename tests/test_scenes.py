"""The shipped scenes: camera geometry from a scene's custom numerics, hashes that name exactly the
files a scene uses, and a camera that never draws the robot's own parts."""

from __future__ import annotations

import numpy as np
import pytest

from pemj import gl
from pemj.assets import mjcf_dir, scene_files, scene_path
from pemj.config import SimConfig
from pemj.dataset import scene_hash

NARROW_SCENE_HASH = "d1630c0a726ed0e7"
"""scene.xml's hash since the first version: results/cae/weights.pt and every run under results/grid-v1
were made from it, so adding another scene beside it must not change it."""


def test_narrow_scene_hash_is_unchanged_by_other_scenes():
    assert scene_hash(SimConfig(scene="scene.xml")) == NARROW_SCENE_HASH
    assert scene_hash(SimConfig(scene="scene_wide.xml")) != NARROW_SCENE_HASH


def test_scene_files_follow_includes_and_textures():
    names = {path.relative_to(mjcf_dir()).as_posix() for path in scene_files(scene_path("scene_wide.xml"))}
    assert names == {"scene_wide.xml", "scene.xml", "gantry.xml", "assets/desk.png", "assets/notebook.png"}


def test_editing_a_texture_changes_the_hash(tmp_path):
    import shutil

    copy = tmp_path / "mjcf"
    shutil.copytree(mjcf_dir(), copy)
    before = scene_hash(SimConfig(scene=str(copy / "scene_wide.xml")))
    (copy / "assets" / "notebook.png").write_bytes((copy / "assets" / "notebook.png").read_bytes() + b"\0")
    assert scene_hash(SimConfig(scene=str(copy / "scene_wide.xml"))) != before


@pytest.mark.parametrize("scene, height_mm, fovy_deg", [("scene.xml", 300.0, 40.0), ("scene_wide.xml", 600.0, 53.0)])
def test_camera_geometry_comes_from_the_scene(scene, height_mm, fovy_deg):
    import mujoco

    from pemj.sim import Gantry

    with Gantry(SimConfig(scene=scene), render=False) as gantry:
        mujoco.mj_kinematics(gantry.model, gantry.data)
        camera = gantry.model.camera("down").id
        assert gantry.data.cam_xpos[camera][2] * 1000.0 == pytest.approx(height_mm)
        assert gantry.model.cam_fovy[camera] == pytest.approx(fovy_deg)


def test_an_impossible_camera_geometry_is_refused(tmp_path):
    import shutil

    from pemj.errors import PemjError
    from pemj.sim import Gantry

    copy = tmp_path / "mjcf"
    shutil.copytree(mjcf_dir(), copy)
    wide = copy / "scene_wide.xml"
    wide.write_text(wide.read_text().replace('name="camera_fovy_deg" data="53"', 'name="camera_fovy_deg" data="190"'))
    with pytest.raises(PemjError, match="camera_fovy_deg must lie in"):
        Gantry(SimConfig(scene=str(wide)), render=False)


@pytest.mark.gl
def test_hiding_the_gantry_changes_no_frame_of_the_narrow_scene():
    """The narrow scene's camera flies below the gantry, so hiding its parts must leave its frames as they were."""
    import mujoco

    from pemj.camera import to_gray
    from pemj.sim import Gantry

    if not gl.backend():
        pytest.skip("no GL")
    rng = np.random.default_rng(0)
    with Gantry(SimConfig(scene="scene.xml")) as gantry, mujoco.Renderer(gantry.model, 64, 64) as everything:
        for _ in range(20):
            gantry.reset(tuple(rng.uniform(0.0, 785.0, 2)))
            hidden = gantry.camera.render(gantry.data)
            everything.update_scene(gantry.data, "down")
            assert np.array_equal(hidden, to_gray(everything.render()))


@pytest.mark.gl
def test_the_wide_camera_sees_the_desk_not_the_carriage():
    from pemj.sim import Gantry

    with Gantry(SimConfig(scene="scene_wide.xml")) as gantry:
        frames = []
        for position in ((0.0, 0.0), (390.0, 390.0), (785.0, 785.0)):
            gantry.reset(position)
            frames.append(gantry.render().astype(float))
    centre = [frame[24:40, 24:40] for frame in frames]
    assert np.abs(centre[0] - centre[1]).mean() > 5 and np.abs(centre[1] - centre[2]).mean() > 5
