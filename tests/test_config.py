"""Config: defaults, overrides, loud failures that name the key and the file."""

from pathlib import Path

import pytest

from pemj.common.config import Config, build_config, config_from_dict, config_to_dict
from pemj.common.errors import PemjError


def test_defaults_follow_the_paper():
    config = Config()
    assert config.run.iterations == 5000
    assert config.goals.grid == 3 and not config.goals.fixed
    assert config.monitor.mse_update_period == 40 and config.monitor.min_dwell == 50
    assert config.models.learning_rate == 1.0


@pytest.mark.parametrize("experiment, fixed_goals, fixed_noise, greedy", [
    (0, False, False, 0.0), (1, True, False, 0.0), (2, False, True, 0.0), (3, True, True, 0.0),
    (4, False, False, 0.03), (5, True, False, 0.03), (6, False, True, 0.03), (7, True, True, 0.03)])
def test_experiment_configs_match_the_papers_table(experiment, fixed_goals, fixed_noise, greedy):
    config = build_config([f"configs/exp{experiment}.yaml"])
    assert (config.goals.fixed, config.monitor.fixed_noise, config.run.greedy_probability) == \
        (fixed_goals, fixed_noise, greedy)


def test_set_overrides_after_files(tmp_path):
    path = tmp_path / "a.yaml"
    path.write_text("run:\n  seed: 3\n  iterations: 10\n")
    config = build_config([path], ["run.seed=7", "models.forward_hidden=[8, 8]"])
    assert config.run.seed == 7 and config.run.iterations == 10
    assert config.models.forward_hidden == (8, 8)


def test_unknown_key_names_key_and_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("monitor:\n  min_dwel: 3\n")
    with pytest.raises(PemjError, match=r"unknown key 'monitor.min_dwel' in .*bad.yaml"):
        build_config([path])


@pytest.mark.parametrize("assignment, message", [
    ("run.iterations=ten", "run.iterations .* must be an integer"),
    ("goals.fixed=3", "goals.fixed .* must be true or false"),
    ("memory.offer_probability=1.5", "probability"),
    ("run.iterations=0", "must be positive"),
    ("cae.architecture=huge", "must be one of light, paper"),
    ("monitor.pe_buffer_min=60", "pe_buffer_min <= pe_buffer_initial"),
    ("monitor.threshold_units=furlongs", "must be one of absolute, slope_noise, initial_mse"),
    ("monitor.t_at_sigma_min=0.5", "t_at_sigma_min must be below monitor.t_at_sigma_max"),
    ("monitor.fraction_at_sigma_max=-0.001", "fraction_at_sigma_min must be below"),
    ("monitor.switch_t=-1", "must not be negative"),
    ("monitor.valence_t_scale=0", "must be positive"),
    ("nosection.key=1", "unknown key 'nosection'"),
    ("run=3", "must be a mapping"),
])
def test_bad_values_fail_with_one_line(assignment, message):
    with pytest.raises(PemjError, match=message) as error:
        build_config([], [assignment])
    assert "\n" not in str(error.value)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(PemjError, match="does not exist"):
        build_config([tmp_path / "nope.yaml"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("run: [unclosed\n")
    with pytest.raises(PemjError, match="not valid YAML"):
        build_config([bad])


def test_resolved_config_round_trips():
    config = build_config(["configs/exp7.yaml"], ["run.seed=4"])
    assert config_from_dict(config_to_dict(config)) == config


def test_threshold_units_default_slope_noise_and_scale_free_keys_accept_negative_ends():
    config = build_config([], ["monitor.threshold_units=absolute", "monitor.t_at_sigma_min=-3",
                               "monitor.fraction_at_sigma_min=-0.002"])
    assert config.monitor.threshold_units == "absolute" and config.monitor.t_at_sigma_min == -3.0
    assert Config().monitor.threshold_units == "slope_noise"


def test_a_run_config_from_before_threshold_units_reads_as_absolute():
    data = config_to_dict(Config())
    del data["monitor"]["threshold_units"]
    assert config_from_dict(data).monitor.threshold_units == "absolute"


def test_cli_config_lists_every_key_with_its_documentation_and_reads_back(tmp_path):
    """`pemj config` prints every key of the resolved config under a comment; the output is an override
    file that gives the same config."""
    import subprocess
    import sys

    import yaml

    from pemj.common.config import field_docs

    result = subprocess.run([sys.executable, "-m", "pemj", "config", "--config", "configs/exp4.yaml", "--set",
                             "run.seed=3"], capture_output=True, text=True, timeout=60,
                            cwd=Path(__file__).resolve().parents[1])
    assert result.returncode == 0, result.stderr
    listed = yaml.safe_load(result.stdout)
    expected = config_to_dict(build_config(["configs/exp4.yaml"], ["run.seed=3"]))
    assert {s: {k: v for k, v in keys.items()} for s, keys in listed.items()} == expected
    lines = result.stdout.splitlines()
    docs = field_docs()
    for section, keys in expected.items():
        for key in keys:
            assert docs[f"{section}.{key}"], f"{section}.{key} has no documentation"
            index = next(i for i, line in enumerate(lines) if line.startswith(f"  {key}:"))
            assert lines[index - 1].startswith("  # "), f"{section}.{key} is listed without its comment"
    path = tmp_path / "listed.yaml"
    path.write_text(result.stdout)
    assert config_to_dict(build_config([path])) == expected


def test_exponent_floats_without_a_dot_are_numbers_in_files_and_sets(tmp_path):
    """PyYAML reads 1e-7 as a string (YAML 1.1 wants a dot); a config must take it as the number it is."""
    from pemj.common.config import build_config

    path = tmp_path / "eps.yaml"
    path.write_text("models:\n  epsilon: 1e-7\n  learning_rate: 5E-1\n")
    config = build_config([path], ["memory.capacity=1000", "monitor.sigma_min=2.5e-2"])
    assert config.models.epsilon == 1e-7 and config.models.learning_rate == 0.5
    assert config.monitor.sigma_min == 0.025
    assert build_config([], ["models.epsilon=1e-08"]).models.epsilon == 1e-8


def test_pemj_config_marks_each_value_an_override_set_with_its_source(tmp_path, capsys):
    from pathlib import Path

    from pemj.cli import main
    from pemj.common.config import build_config, load_yaml

    exp4 = str(Path(__file__).resolve().parents[1] / "configs" / "exp4.yaml")
    assert main(["config", "--config", exp4, "--set", "run.seed=3"]) == 0
    out = capsys.readouterr().out
    assert f"greedy_probability: 0.03  # from {exp4} (default: 0.0)" in out
    assert "seed: 3  # from --set run.seed=3 (default: 0)" in out
    assert sum("# from " in line for line in out.splitlines()) == 2, "the defaults carry no mark"
    (tmp_path / "resolved.yaml").write_text(out)
    load_yaml(tmp_path / "resolved.yaml")
    assert build_config([tmp_path / "resolved.yaml"]) == build_config([exp4], ["run.seed=3"])
