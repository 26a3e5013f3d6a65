"""Task configs load from YAML (pydrake's yaml_load_typed through dvrk_drake.yaml_config); bad fields are
named with the file, fields left out keep the paper's defaults."""

import pytest

from diagrams.cli import main
from diagrams.pipeline import load_task_config
from diagrams.tasks import default_config


def test_task_config_overrides_only_what_the_file_names(tmp_path):
    path = tmp_path / "psm.yaml"
    path.write_text("success_threshold: 0.003\nstart_tip_xyz: [0.55, 0.0, 0.72]\ncamera: {width: 320}\n")
    config = load_task_config("psm-reach", path)
    defaults = default_config("psm-reach")
    assert config.success_threshold == 0.003 and config.start_tip_xyz == [0.55, 0.0, 0.72]
    assert config.camera.width == 320 and config.camera.height == defaults.camera.height
    assert config.step_bound == defaults.step_bound


@pytest.mark.parametrize(
    "text, message",
    [
        ("succes_threshold: 0.003\n", "unknown field 'succes_threshold'"),
        ("camera: {widht: 3}\n", "unknown field 'camera.widht'"),
        ("success_threshold: fast\n", "field 'success_threshold': could not convert string to float: 'fast'"),
        ("max_episode_steps: 2.5\n", "max_episode_steps"),
        ("start_tip_xyz: 0.5\n", "field 'start_tip_xyz'"),
        ("start_tip_xyz: [0.5, 0.1]\n", "start_tip_xyz"),
        ("mode: [kinematic\n", "not valid YAML"),
    ],
)
def test_bad_task_config_names_the_file_and_field(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match="bad.yaml") as error:
        load_task_config("psm-reach", path)
    assert message in str(error.value)


def test_ecm_task_config_keeps_its_task_kind(tmp_path):
    path = tmp_path / "ecm.yaml"
    path.write_text("moving: true\n")
    with pytest.raises(ValueError, match="moving"):
        load_task_config("ecm-static", path)


def test_oracle_refuses_a_bad_task_config(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("step_bond: 0.004\n")
    assert main(["oracle", "--task", "psm-reach", "--task-config", str(path)]) == 2
    assert "step_bond" in capsys.readouterr().out
