"""Config keys the run would ignore are refused (the rigid executor's own keys, the other task
kind's section); relative files resolve once, also in copies made by ``with_overrides``."""

from __future__ import annotations

import itertools

import pytest

from bad_input_files import flow
from physflow.run.config import ConfigError, RigidConfig, load_config
from physflow.run.config_checks import rigid_key_condition
from physflow.tasks import TASK_MODULES, TASK_OBJECT_KINDS


def test_task_kinds_match_the_env_classes():
    from mani_skill.utils.registration import REGISTERED_ENVS

    import physflow.tasks.envs  # noqa: F401  (registers them)

    assert set(TASK_OBJECT_KINDS) == set(TASK_MODULES)
    assert {t: REGISTERED_ENVS[t].cls.OBJECT_KIND for t in TASK_MODULES} == TASK_OBJECT_KINDS


def test_every_rigid_key_applies_somewhere_and_the_executors_differ():
    combos = [RigidConfig(executor=e, release_at_end=r) for e, r in itertools.product(("trajopt", "ee"), (True, False))]
    for key in RigidConfig.model_fields:
        assert any(rigid_key_condition(key, c) is None for c in combos), key
    trajopt, ee = combos[0], combos[2]
    ee_only = sorted(k for k in RigidConfig.model_fields if rigid_key_condition(k, trajopt) and not rigid_key_condition(k, ee))
    assert ee_only == ["approach_height", "mirror_cloud", "settle_steps", "steps_per_waypoint"]
    trajopt_only = sorted(k for k in RigidConfig.model_fields if rigid_key_condition(k, ee))
    assert trajopt_only == sorted(["checkpoint_at", "follow_steps", "held_object", "held_object_margin", "look_pose",
                                   "more_grasps_fallback", "replan_after_grasp", "side_grasp_fallback"]
                                  + [k for k in RigidConfig.model_fields if k.startswith("trajopt_")])
    assert rigid_key_condition("settle_steps", RigidConfig(release_at_end=False)) is None  # the hold after a pour


def test_ee_keys_load_with_the_ee_executor_and_survive_overrides(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowPlaceCup-v1\nrigid: {executor: ee, approach_height: 0.08, mirror_cloud: false}\n")
    cfg = load_config(path).with_overrides(robot="spot_arm", seed=2)
    assert (cfg.robot, cfg.seed, cfg.rigid.approach_height, cfg.rigid.mirror_cloud) == ("spot_arm", 2, 0.08, False)


def test_relative_files_resolve_once_from_any_working_directory(tmp_path, monkeypatch):
    (tmp_path / "dir").mkdir()
    flow().save(tmp_path / "dir" / "flow.npz")
    (tmp_path / "dir" / "cfg.yaml").write_text("task: PhysflowPlaceCup-v1\nflow: {source: file, file: flow.npz}\n")
    monkeypatch.chdir(tmp_path)
    cfg = load_config("dir/cfg.yaml")
    assert cfg.flow.file == tmp_path / "dir" / "flow.npz" and cfg.flow.file.is_absolute()
    assert cfg.with_overrides(seed=4).with_overrides(robot="spot_arm").flow.file == cfg.flow.file


def test_a_good_flow_file_of_the_right_kind_loads(tmp_path):
    flow("deformable").save(tmp_path / "rope.npz")
    (tmp_path / "cfg.yaml").write_text("task: PhysflowStraightenRope-v1\nflow: {source: file, file: rope.npz}\n")
    assert load_config(tmp_path / "cfg.yaml").flow.file == tmp_path / "rope.npz"
    flow("articulated").save(tmp_path / "drawer.npz")
    (tmp_path / "cfg.yaml").write_text("task: PhysflowPlaceCup-v1\nflow: {source: file, file: drawer.npz}\n")
    assert load_config(tmp_path / "cfg.yaml").flow.source == "file"  # rigid tasks take rigid or articulated flows


def test_every_problem_of_a_config_is_listed(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowPlaceCup-v1\nrigid: {approach_height: 0.1, steps_per_waypoint: 3}\n"
                    "deformable: {horizon: 3}\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    lines = str(err.value).splitlines()
    assert [line.split(": ")[1] for line in lines] == ["deformable.horizon", "rigid.approach_height",
                                                       "rigid.steps_per_waypoint"]
    assert all(line.startswith(str(path)) for line in lines)


@pytest.mark.parametrize("extra, ok", [("deformable: {plant: volumetric, twin: identified}\noracle: {rope_particles: false}\n", True),
                                       ("deformable: {plant: volumetric, twin: identified}\n", True),  # perceived by default
                                       ("deformable: {plant: volumetric, twin: identified}\noracle: {rope_particles: true}\n", False),
                                       ("deformable: {twin: identified}\noracle: {rope_particles: false}\n", False)])
def test_an_identified_twin_needs_the_perceived_volumetric_rope(tmp_path, extra, ok):
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowStraightenRope-v1\n" + extra)
    if ok:
        assert load_config(path).deformable.twin == "identified"
        return
    with pytest.raises(ConfigError, match=r"deformable\.twin: identified: .*plant: volumetric and "
                                          r"oracle\.rope_particles: false"):
        load_config(path)
