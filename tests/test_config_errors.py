"""Task configs: the shipped files load; bad files fail naming the file and the key."""

from pathlib import Path

import numpy as np
import pytest

from physflow.robots import ROBOT_UIDS
from physflow.run.config import ConfigError, TaskConfig, load_config
from physflow.tasks import ENV_ONLY_TASK_IDS, TASK_IDS

CONFIG_DIR = Path(__file__).resolve().parents[1] / "tasks" / "configs"


def _write(tmp_path, text: str, name: str = "cfg.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_every_task_and_robot_has_a_valid_config():
    files = sorted(CONFIG_DIR.glob("*.yaml"))
    pairs = {(load_config(f).task, load_config(f).robot) for f in files}
    wanted = {(t, r) for t in TASK_IDS for r in ROBOT_UIDS}
    assert pairs == wanted and len(files) == 2 * len(TASK_IDS)


def test_defaults_fill_missing_sections(tmp_path):
    cfg = load_config(_write(tmp_path, "task: PhysflowOpenDrawer-v1\n"))
    assert cfg.robot == "panda" and cfg.seed == 0
    assert cfg.deformable == TaskConfig.model_fields["deformable"].default
    assert cfg.flow.frame_count == 41 and cfg.flow.source == "embedded"
    assert cfg.name == "OpenDrawer_panda"


def test_unknown_key_names_file_and_dotted_key(tmp_path):
    path = _write(tmp_path, "task: PhysflowOpenDrawer-v1\nflow:\n  candidate: 3\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(path) in str(err.value) and "flow.candidate: unknown key" in str(err.value)


def test_unknown_top_level_key(tmp_path):
    with pytest.raises(ConfigError, match=r"cfg.yaml: horizon: unknown key"):
        load_config(_write(tmp_path, "task: PhysflowOpenDrawer-v1\nhorizon: 5\n"))


def test_wrong_type_names_key_and_value(tmp_path):
    path = _write(tmp_path, "task: PhysflowStraightenRope-v1\ndeformable:\n  num_samples: many\n")
    with pytest.raises(ConfigError, match=r"deformable\.num_samples: Input should be a valid integer.*'many'"):
        load_config(path)


def test_out_of_range_value(tmp_path):
    with pytest.raises(ConfigError, match=r"deformable\.horizon: Input should be greater than or equal to 1"):
        load_config(_write(tmp_path, "task: PhysflowStraightenRope-v1\ndeformable: {horizon: 0}\n"))


def test_unknown_robot_lists_the_known_ones(tmp_path):
    with pytest.raises(ConfigError, match=r"robot: Value error, unknown robot 'ur5'; known: panda, spot_arm"):
        load_config(_write(tmp_path, "task: PhysflowPlaceCup-v1\nrobot: ur5\n"))


def test_unknown_task(tmp_path):
    with pytest.raises(ConfigError, match=r"task: Value error, unknown task 'PhysflowTieKnot-v1'"):
        load_config(_write(tmp_path, "task: PhysflowTieKnot-v1\n"))


def test_a_config_naming_an_env_only_task_is_refused_until_it_has_a_run_path(tmp_path, monkeypatch):
    """Every env has a run path now (``ENV_ONLY_TASK_IDS`` is empty): the refusal is checked on
    one marked env-only for the test."""
    import physflow.run.config as config

    assert ENV_ONLY_TASK_IDS == ()
    task = "PhysflowFoldCloth-v1"
    monkeypatch.setattr(config, "ENV_ONLY_TASK_IDS", (task,))
    with pytest.raises(ConfigError, match=f"{task} has no run path yet"):
        load_config(_write(tmp_path, f"task: {task}\n"))


def test_missing_required_task(tmp_path):
    with pytest.raises(ConfigError, match=r"cfg.yaml: task: Field required"):
        load_config(_write(tmp_path, "robot: panda\n"))


def test_missing_referenced_files(tmp_path):
    with pytest.raises(ConfigError, match=r"goal.keyframes: file not found: .*poses.npy"):
        load_config(_write(tmp_path, "task: PhysflowHangMug-v1\ngoal: {keyframes: poses.npy}\n"))
    with pytest.raises(ConfigError, match=r"flow.file: required when flow.source is 'file'"):
        load_config(_write(tmp_path, "task: PhysflowHangMug-v1\nflow: {source: file}\n"))


def test_relative_files_resolve_against_the_config_folder(tmp_path):
    sub = tmp_path / "cfgs"
    sub.mkdir()
    np.save(sub / "poses.npy", np.tile(np.eye(4), (3, 1, 1)))
    cfg = load_config(_write(sub, "task: PhysflowHangMug-v1\ngoal: {keyframes: poses.npy}\n"))
    assert cfg.goal.keyframes == sub / "poses.npy"


def test_missing_config_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match=r"nope.yaml: config file not found"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match=r"not valid YAML"):
        load_config(_write(tmp_path, "task: [unclosed\n"))
    with pytest.raises(ConfigError, match=r"expected a mapping"):
        load_config(_write(tmp_path, "- a\n- b\n"))


def test_overrides_are_validated(tmp_path):
    cfg = load_config(_write(tmp_path, "task: PhysflowPlaceCup-v1\n"))
    assert cfg.with_overrides(robot="spot_arm", seed=4).name == "PlaceCup_spot_arm"
    with pytest.raises(ConfigError, match=r"unknown robot 'r2d2'"):
        cfg.with_overrides(robot="r2d2")


def test_rigid_executor_key_defaults_to_trajopt_and_is_checked(tmp_path):
    cfg = load_config(_write(tmp_path, "task: PhysflowPlaceCup-v1\n"))
    assert cfg.rigid.executor == "trajopt"
    assert load_config(_write(tmp_path, "task: PhysflowPlaceCup-v1\nrigid: {executor: ee}\n")).rigid.executor == "ee"
    with pytest.raises(ConfigError, match=r"rigid\.executor: Input should be 'trajopt' or 'ee'.*'mpc'"):
        load_config(_write(tmp_path, "task: PhysflowPlaceCup-v1\nrigid: {executor: mpc}\n"))
