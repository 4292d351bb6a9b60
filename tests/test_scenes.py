"""The shipped scenes: camera geometry from a scene's custom numerics, hashes that name exactly the
files a scene uses, and a camera that never draws the robot's own parts."""

from __future__ import annotations

import numpy as np
import pytest

from pemj.world import gl
from pemj.world.assets import mjcf_dir, scene_files, scene_path
from pemj.world.assets import scene_hash as files_hash
from pemj.common.config import SimConfig
from pemj.world.sources import existing_scene


def scene_hash(sim_config):
    """The hash a run resolves for its scene (pemj.world.sources.resolve_world)."""
    return files_hash(existing_scene(sim_config.scene))


NARROW_SCENE_HASH = "d1630c0a726ed0e7"
"""scene.xml's hash since the first version: results/cae/weights.pt and every run under results/grid-v1
were made from it, so adding another scene beside it must not change it."""


WIDE_SCENE_HASH = "c4f5aa3d3ddda7da"
"""scene_wide.xml's hash (world v2): the shipped v2 CAE and every run under results/grid-v2 were made from it."""


def test_narrow_and_wide_scene_hashes_are_unchanged_by_other_scenes():
    assert scene_hash(SimConfig(scene="scene.xml")) == NARROW_SCENE_HASH
    assert scene_hash(SimConfig(scene="scene_wide.xml")) == WIDE_SCENE_HASH
    assert scene_hash(SimConfig()) not in (NARROW_SCENE_HASH, WIDE_SCENE_HASH)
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


@pytest.mark.parametrize("scene, height_mm, fovy_deg", [("scene.xml", 300.0, 40.0), ("scene_wide.xml", 600.0, 53.0),
                                                       ("scene_v3.xml", 600.0, 53.0)])
def test_camera_geometry_comes_from_the_scene(scene, height_mm, fovy_deg):
    import mujoco

    from pemj.world.sim import Gantry

    with Gantry(SimConfig(scene=scene), render=False) as gantry:
        mujoco.mj_kinematics(gantry.model, gantry.data)
        camera = gantry.model.camera("down").id
        assert gantry.data.cam_xpos[camera][2] * 1000.0 == pytest.approx(height_mm)
        assert gantry.model.cam_fovy[camera] == pytest.approx(fovy_deg)


def test_an_impossible_camera_geometry_is_refused(tmp_path):
    import shutil

    from pemj.common.errors import PemjError
    from pemj.world.sim import Gantry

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

    from pemj.world.camera import to_gray
    from pemj.world.sim import Gantry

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
    from pemj.world.sim import Gantry

    with Gantry(SimConfig(scene="scene_wide.xml")) as gantry:
        frames = []
        for position in ((0.0, 0.0), (390.0, 390.0), (785.0, 785.0)):
            gantry.reset(position)
            frames.append(gantry.render().astype(float))
    centre = [frame[24:40, 24:40] for frame in frames]
    assert np.abs(centre[0] - centre[1]).mean() > 5 and np.abs(centre[1] - centre[2]).mean() > 5


@pytest.mark.gl
def test_v3_frames_differ_from_v2_by_at_most_one_gray_level_across_the_desk_and_its_border():
    """World v3 draws the desk and its margin as boxes instead of plane grids: the same poses, inside the
    desk and along the travel's border (where the view reaches past the desk onto the margin), give frames
    within 1 gray level of scene_wide.xml's."""
    from pemj.world.sim import Gantry

    rng = np.random.default_rng(3)
    along = np.linspace(0.0, 0.785, 12)
    edge = np.concatenate([np.stack([along, np.zeros(12)], 1), np.stack([np.full(12, 0.785), along], 1)])
    poses = np.concatenate([rng.uniform(0.0, 0.785, (40, 2)), edge])
    frames = []
    for scene in ("scene_wide.xml", "scene_v3.xml"):
        with Gantry(SimConfig(scene=scene)) as gantry:
            qpos = np.tile(gantry.data.qpos, (len(poses), 1))
            qpos[:, gantry._qadr] = poses
            frames.append(gantry.camera.render_poses(gantry.data, qpos).astype(int))
    difference = np.abs(frames[0] - frames[1])
    assert difference.max() <= 1
    half_view_m = 0.6 * np.tan(np.radians(53.0 / 2))
    desk_low, desk_high = 0.3925 - 0.6, 0.3925 + 0.6
    sees_margin = ((poses - half_view_m < desk_low) | (poses + half_view_m > desk_high)).any(axis=1)
    assert sees_margin.any() and (~sees_margin).any(), "both the desk alone and its border are in the poses"
    assert np.abs(frames[1][sees_margin] - frames[1][~sees_margin][:1]).mean() > 1, "the poses see different views"
