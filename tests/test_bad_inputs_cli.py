"""`physflow run` with bad input: each case exits 2 with a one-line error naming the file, key or
folder, prints no traceback and writes nothing (the folder it ran in is unchanged).

All cases fail before the ManiSkill env is built, so they are fast. The flow files and configs
are spoiled one way each (``bad_input_files``)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import numpy as np
import pytest

from bad_input_files import flow, snapshot, write_bad_flow
from physflow.cli import main

RIGID = "task: PhysflowPlaceCup-v1\n"
ROPE = "task: PhysflowStraightenRope-v1\n"


@pytest.fixture
def work(tmp_path, monkeypatch):
    """An empty working folder with a config sub-folder ``cfg/``."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cfg").mkdir()
    return tmp_path


def _refused(work, capsys, argv, pattern: str) -> str:
    """Run the CLI; assert exit 2, ``pattern`` in stderr, no traceback, nothing written."""
    before = snapshot(work)
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert re.search(pattern, err), err
    assert "Traceback" not in err
    assert snapshot(work) == before
    return err


def _config(work, text: str, name: str = "cfg.yaml"):
    path = work / "cfg" / name
    path.write_text(text)
    return f"cfg/{name}"


# -- flow files (validated when the config loads, before the env's 30-45 s setup) --------------
FLOW_CASES = {
    "truncated": r"flow\.npz: not a readable \.npz file",
    "empty": r"flow\.npz: the file is empty \(0 bytes\)",
    "text": r"flow\.npz: not a readable \.npz file \(it starts with b'points', not a zip archive's header\)",
    "npy": r"flow\.npz: a single \.npy array, not a \.npz file",
    "corrupt_member": r"flow\.npz: corrupt or truncated \.npz member \(BadZipFile: Bad CRC-32 for file 'points\.npy'\)",
    "fps_array": r"flow\.npz: fps: expected a single value, got an array of shape \(2,\)",
    "fps_text": r"flow\.npz: fps: expected a number",
    "version_99": r"flow\.npz: format_version 99, this physflow reads 1",
    "version_text": r"flow\.npz: format_version must be one integer",
    "version_array": r"flow\.npz: format_version must be one integer, got int64 of shape \(2,\)",
    "kind_unknown": r"object_kind: expected one of .*got 'liquid'",
    "nan_visible": r"ObjectFlow\.points: 8 visible entries are not finite \(first at frame 0, point 3\)",
    "missing_visible": r"flow\.npz: missing keys \['visible'\]",
}


@pytest.mark.parametrize("case", sorted(FLOW_CASES))
def test_bad_flow_file(work, capsys, case):
    write_bad_flow(work / "cfg", case)
    cfg = _config(work, RIGID + "flow: {source: file, file: flow.npz}\n")
    err = _refused(work, capsys, ["run", cfg], r"cfg/cfg\.yaml: flow\.file: .*" + FLOW_CASES[case])
    assert f"{work}/cfg/flow.npz" in err  # resolved against the config's folder once (no cfg/cfg/)


def test_rigid_flow_for_the_rope_task(work, capsys):
    flow("rigid").save(work / "cfg" / "flow.npz")
    cfg = _config(work, ROPE + "flow: {source: file, file: flow.npz}\n")
    _refused(work, capsys, ["run", cfg], r"flow\.file: .*flow\.npz holds a rigid flow of 'cup'; "
                                         r"PhysflowStraightenRope-v1 needs a deformable one")


def test_rope_flow_for_a_rigid_task(work, capsys):
    flow("deformable").save(work / "cfg" / "flow.npz")
    cfg = _config(work, RIGID + "flow: {source: file, file: flow.npz}\n")
    _refused(work, capsys, ["run", cfg], r"holds a deformable flow .*PhysflowPlaceCup-v1 needs a rigid or articulated one")


def test_missing_flow_file(work, capsys):
    cfg = _config(work, RIGID + "flow: {source: file, file: gone.npz}\n")
    _refused(work, capsys, ["run", cfg], r"flow\.file: file not found: .*/cfg/gone\.npz")


# -- the YAML itself ------------------------------------------------------------------------
YAML_CASES = {
    "not_utf8": (b"task: PhysflowPlaceCup-v1\ninstruction: caf\xe9\n", r"not UTF-8 text \(line 2, byte 42: b'\\xe9'\); save the config as UTF-8"),
    "empty": (b"", r"the file is empty; a config needs at least a task: key"),
    "bad_yaml": (b"task: [unclosed\n", r"not valid YAML"),
    "list": (b"- a\n- b\n", r"expected a mapping of keys at the top level, got list"),
    "string_for_int": (RIGID.encode() + b"flow: {candidates: '3'}\n",
                       r"flow\.candidates: Input should be a valid integer \(got '3'\)"),
    "float_for_int": (RIGID.encode() + b"camera: {width: 320.5}\n", r"camera\.width: Input should be a valid integer"),
    "int_for_bool": (RIGID.encode() + b"execution: {video: 1}\n", r"execution\.video: Input should be a valid boolean"),
    "string_for_float": (RIGID.encode() + b"flow: {fps: '16'}\n", r"flow\.fps: Input should be a valid number"),
    "unknown_key": (RIGID.encode() + b"flow: {candidate: 3}\n", r"flow\.candidate: unknown key"),
    "ee_key_with_trajopt": (RIGID.encode() + b"rigid: {approach_height: 0.1}\n",
                            r"rigid\.approach_height: applies only with rigid\.executor: ee \(this config: executor trajopt"),
    "trajopt_key_with_ee": (RIGID.encode() + b"rigid: {executor: ee, follow_steps: 200}\n",
                            r"rigid\.follow_steps: applies only with rigid\.executor: trajopt"),
    "checkpoint_without_release": (RIGID.encode() + b"rigid: {release_at_end: false, checkpoint_at: 0.5}\n",
                                   r"rigid\.checkpoint_at: applies only with rigid\.executor: trajopt with release_at_end: true"),
    "settle_steps_with_trajopt_release": (RIGID.encode() + b"rigid: {settle_steps: 4}\n",
                                          r"rigid\.settle_steps: applies only with rigid\.executor: ee, or release_at_end: false"),
    "rigid_section_for_rope": (ROPE.encode() + b"rigid: {release_at_end: false}\n",
                               r"rigid\.release_at_end: the PhysflowStraightenRope-v1 task runs the deformable executor"),
    "deformable_section_for_rigid": (RIGID.encode() + b"deformable: {horizon: 4}\n",
                                     r"deformable\.horizon: the PhysflowPlaceCup-v1 task runs the rigid executor"),
    "custom_task": (b"task: PhysflowCustomRigid-v1\n",
                    r"task: PhysflowCustomRigid-v1 needs a Python object; run it with physflow\.run\.custom\.run_custom_rigid"),
    "unknown_task": (b"task: PhysflowTieKnot-v1\n", r"task: Value error, unknown task 'PhysflowTieKnot-v1'"),
    "unknown_robot": (RIGID.encode() + b"robot: ur5\n", r"robot: Value error, unknown robot 'ur5'; known: panda, spot_arm"),
    "negative_seed": (RIGID.encode() + b"seed: -3\n", r"seed: Input should be greater than or equal to 0"),
}


@pytest.mark.parametrize("case", sorted(YAML_CASES))
def test_bad_yaml(work, capsys, case):
    text, pattern = YAML_CASES[case]
    (work / "cfg" / "cfg.yaml").write_bytes(text)
    _refused(work, capsys, ["run", "cfg/cfg.yaml"], r"physflow: config error:\ncfg/cfg\.yaml: " + pattern)


def test_flow_file_given_but_not_read(work, capsys):
    flow().save(work / "cfg" / "flow.npz")
    cfg = _config(work, RIGID + "flow: {file: flow.npz}\n")
    _refused(work, capsys, ["run", cfg], r"flow\.file: read only with flow\.source: file \(this config: embedded\)")


KEYFRAME_CASES = {
    "shape": (lambda p: np.save(p, np.zeros((3, 3, 3))),
              r"expected \(M >= 1, 4, 4\) poses of numbers, got float64 of shape \(3, 3, 3\)"),
    "text_array": (lambda p: np.save(p, np.full((1, 4, 4), "a")), r"expected \(M >= 1, 4, 4\) poses of numbers, got <U1"),
    "not_npy": (lambda p: p.write_text("1 0 0 0\n"), r"not a \.npy file \(it starts with b'1 0 0 '\)"),
    "scaled": (lambda p: np.save(p, np.tile(np.diag([2.0, 2.0, 2.0, 1.0]), (2, 1, 1))),
               r"pose 0 is not a finite rigid transform"),
}


@pytest.mark.parametrize("case", sorted(KEYFRAME_CASES))
def test_bad_goal_keyframes(work, capsys, case):
    write, pattern = KEYFRAME_CASES[case]
    write(work / "cfg" / "poses.npy")
    cfg = _config(work, "task: PhysflowHangMug-v1\ngoal: {keyframes: poses.npy}\n")
    _refused(work, capsys, ["run", cfg], r"goal\.keyframes: .*/cfg/poses\.npy: " + pattern)


def test_keyframes_for_the_rope(work, capsys):
    np.save(work / "cfg" / "poses.npy", np.tile(np.eye(4), (2, 1, 1)))
    cfg = _config(work, ROPE + "goal: {keyframes: poses.npy}\n")
    _refused(work, capsys, ["run", cfg], r"goal\.keyframes: rigid object poses, but PhysflowStraightenRope-v1 moves a rope")


def test_missing_config_and_a_folder_for_a_config(work, capsys):
    _refused(work, capsys, ["run", "cfg/nope.yaml"], r"cfg/nope\.yaml: config file not found")
    _refused(work, capsys, ["run", "cfg"], r"cfg: config file not found")


def test_negative_seed_override(work, capsys):
    cfg = _config(work, RIGID)
    _refused(work, capsys, ["run", cfg, "--seed", "-1"], r"seed: Input should be greater than or equal to 0 \(got -1\)")


def test_unknown_robot_override_is_an_argparse_error(work, capsys):
    cfg = _config(work, RIGID)
    before = snapshot(work)
    with pytest.raises(SystemExit) as exit_:
        main(["run", cfg, "--robot", "ur5"])
    assert exit_.value.code == 2
    assert "invalid choice: 'ur5'" in capsys.readouterr().err
    assert snapshot(work) == before


# -- the run folder -------------------------------------------------------------------------
def _existing_run(folder, extra: str | None = None):
    folder.mkdir(parents=True)
    (folder / "results.json").write_text('{"layout_version": 1, "task": "PhysflowPlaceCup-v1"}\n')
    (folder / "images").mkdir()
    if extra:
        (folder / extra).write_text("my notes\n")


def test_out_is_the_working_directory(work, capsys):
    _refused(work, capsys, ["run", _config(work, RIGID), "--out", "."],
             r"\.: is the working directory or a folder above it; a run needs a folder of its own")
    _refused(work, capsys, ["run", _config(work, RIGID), "--out", ".."], r"\.\.: is the working directory or a folder above it")


def test_out_is_a_foreign_folder(work, capsys):
    (work / "photos").mkdir()
    (work / "photos" / "a.jpg").write_bytes(b"\xff\xd8")
    _refused(work, capsys, ["run", _config(work, RIGID), "--out", "photos", "--force"],
             r"photos: holds 1 entries physflow did not write \(a\.jpg\); physflow replaces only its own run folders")


def test_out_is_a_run_folder_with_the_users_files(work, capsys):
    _existing_run(work / "old", extra="notes.txt")
    _refused(work, capsys, ["run", _config(work, RIGID), "--out", "old", "--force"],
             r"old: holds 1 entries physflow did not write \(notes\.txt\)")


def test_out_holds_an_earlier_run_and_no_force(work, capsys):
    _existing_run(work / "old")
    _refused(work, capsys, ["run", _config(work, RIGID), "--out", "old"],
             r"old: holds an earlier run; pass --force to replace it, or choose another --out")


def test_default_folder_holds_an_earlier_run_and_no_force(work, capsys):
    _existing_run(work / "out" / "runs" / "PlaceCup_panda_seed0")
    _refused(work, capsys, ["run", _config(work, RIGID)], r"out/runs/PlaceCup_panda_seed0: holds an earlier run; pass --force")


def test_out_is_a_file(work, capsys):
    (work / "result.txt").write_text("keep me\n")
    _refused(work, capsys, ["run", _config(work, RIGID), "--out", "result.txt", "--force"],
             r"result\.txt: is a file, not a folder; physflow does not replace it")


def test_out_below_a_file(work, capsys):
    (work / "result.txt").write_text("keep me\n")
    _refused(work, capsys, ["run", _config(work, RIGID), "--out", "result.txt/run"],
             r"result\.txt/run: cannot be created: .*result\.txt is a file")


def test_out_is_a_symbolic_link(work, capsys):
    _existing_run(work / "real")
    os.symlink(work / "real", work / "link")
    _refused(work, capsys, ["run", _config(work, RIGID), "--out", "link", "--force"],
             r"link: is a symbolic link; physflow does not replace it")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_out_in_a_read_only_folder(work, capsys):
    (work / "locked").mkdir()
    os.chmod(work / "locked", 0o555)
    try:
        _refused(work, capsys, ["run", _config(work, RIGID), "--out", "locked/run"],
                 r"locked/run: cannot be created: no write permission in .*locked")
    finally:
        os.chmod(work / "locked", 0o755)


def test_a_relative_flow_file_is_found_from_another_working_directory(work, capsys):
    # `physflow run cfg/cfg.yaml` used to look for cfg/cfg/flow.npz; the config loads, and the
    # run stops only at the (foreign) run folder
    flow().save(work / "cfg" / "flow.npz")
    (work / "photos").mkdir()
    (work / "photos" / "a.jpg").write_bytes(b"\xff\xd8")
    err = _refused(work, capsys, ["run", _config(work, RIGID + "flow: {source: file, file: flow.npz}\n"),
                                  "--robot", "spot_arm", "--out", "photos"], r"physflow: run folder error:\nphotos: holds 1")
    assert "config error" not in err


def test_the_installed_command_prints_no_traceback(work):
    (work / "cfg" / "cfg.yaml").write_text(RIGID + "flow: {candidates: '3'}\n")
    before = snapshot(work)
    done = subprocess.run([sys.executable, "-m", "physflow.cli", "run", "cfg/cfg.yaml"], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == ["physflow: config error:",
                                                "cfg/cfg.yaml: flow.candidates: Input should be a valid integer (got '3')"]
    assert snapshot(work) == before


def test_demo_output_below_a_file(work, capsys):
    (work / "picture.png").write_bytes(b"\x89PNG")
    _refused(work, capsys, ["demo", "--out", "picture.png/demo"],
             r"physflow: demo output error:\npicture\.png/demo: cannot be a folder: picture\.png is a file")


def test_ctrl_c_is_one_line_and_exit_130(work, capsys, monkeypatch):
    import physflow.cli as cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_run", interrupted)
    assert main(["run", _config(work, RIGID)]) == 130
    assert capsys.readouterr().err == "physflow: interrupted (a run folder appears only once its run completes)\n"
