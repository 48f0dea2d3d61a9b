"""The ``oracle:`` section and the ``privileged`` record: which simulator truths a run read."""

from pathlib import Path
from types import SimpleNamespace

import pytest

from physflow.run.config import ConfigError, OracleConfig, load_config
from physflow.run.oracle import PERCEIVED_BY_DEFAULT, TRUTHS, OracleRequired, Truths, _perceived_paths, resolved_switches

CONFIG_DIR = Path(__file__).resolve().parents[1] / "tasks" / "configs"


def test_a_truth_is_recorded_when_read_and_only_then():
    truths = Truths(dict.fromkeys(TRUTHS, True) | {"grounding": False})
    assert truths.used == []
    assert truths.use("video_goal") is True and truths.use("obstacles") is True
    assert truths.use("grounding") is False  # off: the caller perceives it instead
    truths.use("video_goal")
    assert truths.used == ["video_goal", "obstacles"]  # TRUTHS order, once each


def test_require_of_a_switched_off_truth_names_the_key():
    truths = Truths(dict.fromkeys(TRUTHS, True) | {"rope_particles": False})
    with pytest.raises(OracleRequired, match=r"oracle\.rope_particles: the rope MPC has no perceived replacement"):
        truths.require("rope_particles", "the rope MPC")
    assert truths.used == []
    truths.require("table_height", "the rope MPC")
    assert truths.used == ["table_height"]


def test_unknown_or_missing_switches_are_errors():
    with pytest.raises(KeyError, match="unknown truth 'camera'"):
        Truths(dict.fromkeys(TRUTHS, True)).use("camera")
    with pytest.raises(ValueError, match=r"missing \['video_goal'\]"):
        Truths({k: True for k in TRUTHS if k != "video_goal"})
    with pytest.raises(ValueError, match="resolved first"):
        Truths(OracleConfig().model_dump())


def test_config_has_one_switch_per_truth_and_rejects_unknown_ones(tmp_path):
    assert set(OracleConfig.model_fields) == set(TRUTHS)
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowPlaceCup-v1\noracle: {segmentation: false}\n")
    with pytest.raises(ConfigError, match=r"cfg.yaml: oracle.segmentation: unknown key"):
        load_config(path)


def test_a_switch_off_without_a_perceived_replacement_fails_at_load(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowStraightenRope-v1\noracle: {rope_particles: false}\n")
    with pytest.raises(ConfigError, match=r"cfg.yaml: oracle.rope_particles: cannot be off for PhysflowStraightenRope"):
        load_config(path)
    # the drawer's handle is read by the ee executor only
    path.write_text("task: PhysflowOpenDrawer-v1\nrigid: {executor: ee}\noracle: {handle_pose: false}\n")
    with pytest.raises(ConfigError, match=r"oracle.handle_pose"):
        load_config(path)
    path.write_text("task: PhysflowOpenDrawer-v1\noracle: {handle_pose: false, object_at_rest: false}\n")
    assert load_config(path).oracle.handle_pose is False


def test_shipped_configs_load_with_their_oracles():
    for f in sorted(CONFIG_DIR.glob("*.yaml")):
        assert isinstance(load_config(f).oracle, OracleConfig)


def test_every_shipped_config_perceives_every_truth_its_task_reads():
    """Each shipped config's left-out switches resolve to its task's whole perceived set (the
    rope's and the toy's particles included); the ones left on are truths its path never reads
    (the drawer handle's with the ee executor, another task's particles, the task's boxes on the
    toy's and the towel's MPC, which has no collision world)."""
    for f in sorted(CONFIG_DIR.glob("*.yaml")):
        cfg = load_config(f)
        off = {k for k, v in resolved_switches(cfg).items() if not v}
        assert off == set(PERCEIVED_BY_DEFAULT[(cfg.task, cfg.robot)]), f.name
        assert set(TRUTHS) - off <= {"handle_pose", "rope_particles", "object_particles", "obstacles"}, f.name
        assert cfg.rigid.executor != "ee" or cfg.task != "PhysflowOpenDrawer-v1", f.name


def test_grounding_without_labels_needs_a_described_object_or_its_cabinet(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowPlaceCup-v1\noracle: {grounding: false, table_height: false}\n")
    assert load_config(path).oracle.grounding is False
    # the drawer: the front of its cabinet's cluster (physflow.flow.front_part)
    path.write_text("task: PhysflowOpenDrawer-v1\noracle: {grounding: false}\n")
    assert load_config(path).oracle.grounding is False
    # a task that states nothing of its object (your own rigid object, given in Python) has none
    assert not _perceived_paths()["grounding"](SimpleNamespace(task="PhysflowCustomRigid-v1"))


def test_goal_oracles_off_need_a_goal_stated_relative_to_a_target(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowInsertBlock-v1\noracle: {video_goal: false, selector_goal: false, obstacles: false}\n")
    assert not load_config(path).oracle.video_goal
    path.write_text("task: PhysflowHangMug-v1\noracle: {video_goal: false, selector_goal: false}\n")
    assert not load_config(path).oracle.selector_goal  # the goal on the perceived rack's peg
    path.write_text("task: PhysflowOpenDrawer-v1\noracle: {video_goal: false, selector_goal: false}\n")
    assert not load_config(path).oracle.selector_goal  # the stated opening out of the perceived front
    rigid = SimpleNamespace(task="PhysflowCustomRigid-v1", goal=SimpleNamespace(keyframes=None))
    assert not _perceived_paths()["video_goal"](rigid)  # a goal pose, no target to state it against
    assert not _perceived_paths()["selector_goal"](rigid)


def test_left_out_switches_take_the_measured_default_of_the_task_and_robot(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowPlaceCup-v1\nrobot: panda\noracle: {obstacles: true}\n")
    cfg = load_config(path)
    switches = resolved_switches(cfg)
    perceived = set(PERCEIVED_BY_DEFAULT[("PhysflowPlaceCup-v1", "panda")])
    assert switches["obstacles"] is True  # set in the file
    assert {k for k, v in switches.items() if not v} == perceived - {"obstacles"}
    # another task for the same file: its own defaults (StraightenRope on the chain plant, which no
    # depth sensor renders: its set does not apply, every switch stays on)
    rope = load_config(path).with_overrides(task="PhysflowStraightenRope-v1")
    assert rope.deformable.plant == "chain" and all(resolved_switches(rope).values())
    # InsertBlock with the Panda: every replaceable switch off, the imagined video's robot too
    block = load_config(path).with_overrides(task="PhysflowInsertBlock-v1")
    assert {k for k, v in resolved_switches(block).items() if not v} == perceived - {"obstacles"} | {
        "video_robot_hidden"}
    path.write_text("task: PhysflowHangMug-v1\nrobot: spot_arm\n")
    assert {k for k, v in resolved_switches(load_config(path)).items() if not v} == perceived
    # OpenDrawer: the drawer as its cabinet's front; with the ee executor the handle's pose is still read
    path.write_text("task: PhysflowOpenDrawer-v1\nrobot: spot_arm\n")
    off = {k for k, v in resolved_switches(load_config(path)).items() if not v}
    assert off == set(PERCEIVED_BY_DEFAULT[("PhysflowOpenDrawer-v1", "spot_arm")]) and "grounding" in off
    path.write_text("task: PhysflowOpenDrawer-v1\nrigid: {executor: ee}\n")
    assert resolved_switches(load_config(path))["handle_pose"]


def test_rope_to_shape_perceives_its_rope_by_default_only_where_a_sensor_sees_it(tmp_path):
    """On the volumetric plant every switch left out is perceived; on the chain plant, which no
    depth sensor renders, the measured set does not apply: every switch stays on (and the config
    still loads)."""
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowRopeToShape-v1\nrobot: spot_arm\ndeformable: {plant: volumetric}\n")
    perceived = set(PERCEIVED_BY_DEFAULT[("PhysflowRopeToShape-v1", "spot_arm")])
    assert "rope_particles" in perceived
    assert {k for k, v in resolved_switches(load_config(path)).items() if not v} == perceived
    path.write_text("task: PhysflowRopeToShape-v1\nrobot: spot_arm\ndeformable: {plant: chain}\n")
    assert all(resolved_switches(load_config(path)).values())
    for robot in ("panda", "spot"):
        shipped = load_config(Path(__file__).parent.parent / "tasks" / "configs" / f"rope_to_shape_{robot}.yaml")
        assert shipped.deformable.plant == "volumetric" and not any(
            v for k, v in resolved_switches(shipped).items() if k in perceived)
