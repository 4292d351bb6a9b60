"""N flows through everything: a 1-joint and a 4-joint toy body run end to end on the tiny config, through the CLI.

Each toy is a user's own MJCF that follows docs/bodies.md's convention (position actuators, the camera ``down``,
the v3 desk), written into a copy of the shipped ``mjcf/`` folder so that it includes ``desk_v3.xml`` as the
shipped arms do; no pemj code knows it. The run scans the body's motor sample, trains the tiny CAE on it, runs
the loop and plots; a run cut at iteration 10 and resumed gives the same bytes; the metrics have one command,
intended and position column per actuator.
A malformed body gets one line per fault, and the look-up world refuses N ≠ 2.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from pemj.world.assets import mjcf_dir
from pemj.cli import main
from pemj.common.config import SimConfig
from pemj.common.errors import PemjError
from pemj.experiment.runlog import RunLog

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")

TOY_HINGE = """
<mujoco model="toy{n}">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" integrator="Euler"/>
  <worldbody>
    {chain}
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""
"""A planar chain of ``n`` hinges about z from a base over the desk, the camera at its tip looking down."""


def _toy_body(n: int, link_m: float, range_deg: float, base: tuple[float, float]) -> str:
    """The MJCF of an ``n``-hinge toy arm: links of ``link_m``, each joint ±``range_deg`` (ctrlrange in rad)."""
    opening = []
    for k in range(1, n + 1):
        pos = f"{base[0]} {base[1]} 0.62" if k == 1 else f"{link_m} 0 0"
        opening.append(f'<body name="toy_link{k}" pos="{pos}"><joint name="t{k}" type="hinge" axis="0 0 1" '
                       f'range="{-range_deg - 1} {range_deg + 1}" damping="5" armature="0.05"/>'
                       f'<geom type="box" pos="{link_m / 2} 0 0" size="{link_m / 2} 0.01 0.01" mass="0.1" '
                       'contype="0" conaffinity="0" group="1"/>')
    camera = f'<camera name="down" pos="{link_m} 0 -0.02" fovy="53" mode="fixed"/>'
    chain = "".join(opening) + camera + "</body>" * n
    radians = np.radians(range_deg)
    actuators = "".join(f'<position name="t{k}" joint="t{k}" kp="100" ctrlrange="{-radians} {radians}"/>'
                        for k in range(1, n + 1))
    return TOY_HINGE.format(n=n, chain=chain, actuators=actuators)


def _scene(folder: Path, name: str, body: str) -> Path:
    """``folder/scene_<name>.xml``: the v3 desk and ``body`` (written beside it as ``<name>.xml``)."""
    (folder / f"{name}.xml").write_text(body)
    scene = folder / f"scene_{name}.xml"
    scene.write_text(f'<mujoco model="{name}"><include file="desk_v3.xml"/><include file="{name}.xml"/></mujoco>')
    return scene


@pytest.fixture(scope="module")
def toy_folder(tmp_path_factory) -> Path:
    """A copy of the shipped mjcf/ folder with the toy bodies beside the arms."""
    folder = tmp_path_factory.mktemp("mjcf")
    shutil.copytree(mjcf_dir(), folder, dirs_exist_ok=True)
    _scene(folder, "toy1", _toy_body(1, 0.25, 80.0, (0.3925, 0.3925)))
    _scene(folder, "toy4", _toy_body(4, 0.12, 25.0, (0.15, 0.3925)))
    return folder


@pytest.mark.gl
@pytest.mark.parametrize("joints", [1, 4])
def test_a_toy_body_runs_end_to_end_through_the_cli_and_resumes(toy_folder, joints, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PEMJ_CACHE", str(tmp_path / "cache"))
    scene = toy_folder / f"scene_toy{joints}.xml"
    out = tmp_path / "run"
    argv = ["run", "--config", TINY, "--set", f"sim.scene={scene}", "--iterations", "24", "--out", str(out)]
    assert main(argv) == 0
    progress = [line for line in capsys.readouterr().err.splitlines() if line.startswith("pemj: iteration 24/24")]
    assert progress and f"in the gantry world, body scene_toy{joints}.xml, " in progress[-1], "the body is named"
    log = RunLog(out)
    info = log.read_info()
    assert info["status"] == "finished"
    assert info["motor_names"] == [f"t{k}" for k in range(1, joints + 1)]
    metrics = log.read_metrics()
    for kind in ("command", "intended", "position"):
        names = [name for name in metrics if name.startswith(f"{kind}_")]
        assert names == [f"{kind}_t{k}" for k in range(1, joints + 1)]
    commands = np.stack([metrics[f"command_t{k}"] for k in range(1, joints + 1)], axis=1)
    assert commands.shape == (24, joints) and np.all((commands >= 0.0) & (commands <= 1.0))
    assert np.all(np.isfinite(metrics["look_x_mm"])) and np.all(np.isfinite(metrics["heading_deg"]))
    assert np.ptp(metrics["heading_deg"]) > 0.0, "a hinge body's view turns"
    goals = np.load(out / "goals.npz")
    assert goals["commands"].shape[-1] == joints and goals["looks_mm"].shape[-1] == 2
    for figure in ("exploration.png", "goal_spread.png", "mse.png", "dynamics.png", "camera.gif"):
        assert (out / "figures" / figure).is_file(), figure

    from pemj.common.config import config_from_dict
    from pemj.experiment.loop import start_run

    cut = tmp_path / "cut"

    def interrupt(iteration, row):
        if iteration == 15:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        start_run(config_from_dict(log.read_config()), cut, interrupt)
    assert main(["run", "--resume", str(cut), "--no-plots"]) == 0
    assert RunLog(cut).metrics_path().read_bytes() == log.metrics_path().read_bytes()
    resumed = RunLog(cut).read_info()
    assert info["memory_far_space"] == resumed["memory_far_space"] == "look_mm", "coverage over the desk, in mm"
    assert resumed["memory_far_share"] == info["memory_far_share"], "the memory's look points survive a resume"
    assert 0.0 <= info["memory_far_share"] <= 1.0


def test_the_look_up_world_refuses_a_body_that_is_not_two_axes(toy_folder, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PEMJ_CACHE", str(tmp_path / "cache"))
    scene = toy_folder / "scene_toy4.xml"
    code = main(["run", "--config", TINY, "--set", f"sim.scene={scene}", "--set", "sim.world=lookup",
                 "--out", str(tmp_path / "run")])
    error = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(error) == 1
    assert "look-up world is the authors' 2-axis rig" in error[0] and "4 actuators" in error[0]
    assert not (tmp_path / "run").exists()


MALFORMED = {
    "no camera": ('<mujoco><include file="desk_v3.xml"/><worldbody><body pos="0.4 0.4 0.6">'
                  '<joint name="a" type="hinge" axis="0 0 1"/><geom size="0.01" mass="0.1"/></body></worldbody>'
                  '<actuator><position joint="a" kp="10" ctrlrange="-1 1"/></actuator></mujoco>',
                  "no camera named 'down'"),
    "no actuator": ('<mujoco><include file="desk_v3.xml"/><worldbody><body pos="0.4 0.4 0.6">'
                    '<joint name="a" type="hinge" axis="0 0 1"/><geom size="0.01" mass="0.1"/>'
                    '<camera name="down"/></body></worldbody></mujoco>', "has no actuators"),
    "not a position actuator": ('<mujoco><include file="desk_v3.xml"/><worldbody><body pos="0.4 0.4 0.6">'
                                '<joint name="a" type="hinge" axis="0 0 1"/><geom size="0.01" mass="0.1"/>'
                                '<camera name="down"/></body></worldbody><actuator><motor name="m" joint="a"/>'
                                '</actuator></mujoco>', "'m' is not a position actuator"),
    "no control range": ('<mujoco><include file="desk_v3.xml"/><worldbody><body pos="0.4 0.4 0.6">'
                         '<joint name="a" type="hinge" axis="0 0 1"/><geom size="0.01" mass="0.1"/>'
                         '<camera name="down"/></body></worldbody><actuator><position name="p" joint="a" kp="10"/>'
                         '</actuator></mujoco>', "'p' has no ctrlrange"),
    "empty control range": ('<mujoco><include file="desk_v3.xml"/><worldbody><body pos="0.4 0.4 0.6">'
                            '<joint name="a" type="hinge" axis="0 0 1"/><geom size="0.01" mass="0.1"/>'
                            '<camera name="down"/></body></worldbody><actuator><position name="p" joint="a" '
                            'kp="10" ctrlrange="0.5 0.5"/></actuator></mujoco>', "'p' has an empty ctrlrange"),
    "camera leaves the desk": ('<mujoco><include file="desk_v3.xml"/><worldbody><body pos="0.4 0.4 0.6">'
                               '<joint name="a" type="slide" axis="1 0 0"/><geom size="0.01" mass="0.1"/>'
                               '<camera name="down"/></body></worldbody><actuator><position name="p" joint="a" '
                               'kp="10" ctrlrange="0 2"/></actuator></mujoco>', "off the desk"),
}


@pytest.mark.parametrize("fault", sorted(MALFORMED))
def test_a_malformed_body_gets_one_line(toy_folder, fault, tmp_path, monkeypatch, capsys):
    from pemj.world.sim import Body

    text, expected = MALFORMED[fault]
    scene = toy_folder / f"bad_{fault.replace(' ', '_')}.xml"
    scene.write_text(text)
    with pytest.raises(PemjError, match=expected):
        Body(SimConfig(scene=str(scene)), render=False)
    monkeypatch.setenv("PEMJ_CACHE", str(tmp_path / "cache"))
    code = main(["run", "--config", TINY, "--set", f"sim.scene={scene}", "--out", str(tmp_path / "run")])
    error = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(error) == 1 and expected.split("'")[0].strip() in error[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.gl
def test_pemj_diagnose_measures_a_body_by_where_its_camera_looks(toy_folder, tmp_path, monkeypatch, capsys):
    import json

    monkeypatch.setenv("PEMJ_CACHE", str(tmp_path / "cache"))
    scene = toy_folder / "scene_toy4.xml"
    out = tmp_path / "diagnose"
    assert main(["diagnose", "--config", TINY, "--set", f"sim.scene={scene}", "--updates", "20", "--memory", "100",
                 "--out", str(out)]) == 0
    result = json.loads((out / "diagnostics.json").read_text())
    assert result["motor_size"] == 4 and len(result["affine_inverse"]["r2_axes"]) == 4
    view = result["affine_view"]
    assert result["criteria"]["affine_r2"]["value"] == view["r2_look"]
    assert view["r2_heading"] is not None and view["heading_spread_deg"] > 0.0
    assert (out / "learnability.png").is_file() and "look point" in (out / "diagnostics.md").read_text()


MORE_MALFORMED = {
    "a geared actuator": ('<position name="p" joint="a" kp="10" gear="2" ctrlrange="-1 1"/>', "has gear 2"),
    "two actuators on one joint": ('<position name="p" joint="a" kp="10" ctrlrange="-1 1"/>'
                                   '<position name="q" joint="a" kp="10" ctrlrange="-1 1"/>',
                                   "drives a joint another actuator drives"),
    "a comma in a name": ('<position name="p,1" joint="a" kp="10" ctrlrange="-1 1"/>', "names metrics columns"),
    "an unlimited control range": ('<position name="p" joint="a" kp="10" ctrlrange="-1 1" ctrllimited="false"/>',
                                   "has ctrllimited false"),
}


@pytest.mark.parametrize("fault", sorted(MORE_MALFORMED))
def test_more_malformed_actuators_get_one_line(toy_folder, fault):
    from pemj.world.sim import Body

    actuators, expected = MORE_MALFORMED[fault]
    scene = toy_folder / f"bad_{fault.replace(' ', '_')}.xml"
    scene.write_text('<mujoco><include file="desk_v3.xml"/><worldbody><body pos="0.4 0.4 0.6">'
                     '<joint name="a" type="hinge" axis="0 0 1"/><geom size="0.01" mass="0.1"/>'
                     f'<camera name="down"/></body></worldbody><actuator>{actuators}</actuator></mujoco>')
    with pytest.raises(PemjError, match=expected):
        Body(SimConfig(scene=str(scene)), render=False)


def test_the_gantrys_own_world_benchmark_refuses_another_body_in_one_line(capsys):
    assert main(["bench", "world", "--set", "sim.scene=scene_v3_arm3.xml", "--quick"]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "measures the gantry" in error[0]
