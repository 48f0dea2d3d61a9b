"""What `physflow run` may replace: run folders (with --force) and nothing else; partial folders of
killed runs cleaned once their process is gone; a run that fails leaves nothing behind."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from bad_input_files import snapshot
from physflow.run.folders import (RunFolderError, check_run_folder, clean_stale_partials, is_run_folder,
                                  partial_folder, swap_into_place)


def _run(folder, marker: str = "old"):
    folder.mkdir(parents=True)
    (folder / "results.json").write_text(json.dumps({"layout_version": 1, "marker": marker}))
    (folder / "flows").mkdir()
    (folder / "flows" / "candidate_00.npz").write_bytes(b"PK")
    return folder


def _dead_pid() -> int:
    """The PID of a process that has exited (and been reaped)."""
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(done.stdout)


def test_what_counts_as_a_run_folder(tmp_path):
    assert is_run_folder(_run(tmp_path / "a"))
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "results.json").write_text('{"success": true}')  # another tool's results
    assert not is_run_folder(tmp_path / "b")
    _run(tmp_path / "c")
    (tmp_path / "c" / "notes.txt").write_text("mine")
    assert not is_run_folder(tmp_path / "c")
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "results.json").write_bytes(b"\xff\xfe")
    assert not is_run_folder(tmp_path / "d")


def test_absent_and_empty_folders_are_written(tmp_path):
    check_run_folder(tmp_path / "new" / "run")
    (tmp_path / "empty").mkdir()
    check_run_folder(tmp_path / "empty")


def test_a_run_is_replaced_only_with_force(tmp_path):
    old = _run(tmp_path / "run")
    with pytest.raises(RunFolderError, match=r"holds an earlier run; pass --force"):
        check_run_folder(old)
    check_run_folder(old, force=True)


def test_swap_replaces_an_earlier_run_and_removes_it(tmp_path):
    final = _run(tmp_path / "run", "old")
    new = _run(partial_folder(final), "new")
    swap_into_place(new, final, force=True)
    assert json.loads((final / "results.json").read_text())["marker"] == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # neither the partial nor the old one left


def test_swap_into_an_empty_folder(tmp_path):
    (tmp_path / "run").mkdir()
    swap_into_place(_run(partial_folder(tmp_path / "run"), "new"), tmp_path / "run")
    assert json.loads((tmp_path / "run" / "results.json").read_text())["marker"] == "new"


def test_a_folder_that_turned_foreign_during_the_run_is_left_alone(tmp_path):
    final = tmp_path / "run"
    tmp = _run(partial_folder(final), "new")
    final.mkdir()
    (final / "thesis.tex").write_text("do not delete")  # written while the run was going
    before = snapshot(final)
    with pytest.raises(RunFolderError, match=r"holds 1 entries physflow did not write \(thesis\.tex\)"):
        swap_into_place(tmp, final, force=True)
    assert snapshot(final) == before


def test_partials_of_dead_processes_are_removed_and_live_ones_kept(tmp_path):
    final = tmp_path / "run"
    dead = _run(partial_folder(final, _dead_pid()))
    dead_old = _run(tmp_path / f".other.old-{_dead_pid()}")
    live = _run(partial_folder(final, os.getppid()))  # the test runner's parent: alive
    mine = _run(partial_folder(final))  # this process's leftover of an earlier run
    user = tmp_path / ".notes.partial-draft"
    user.mkdir()
    removed = clean_stale_partials(tmp_path)
    assert sorted(removed) == sorted([dead, dead_old, mine])
    assert live.is_dir() and user.is_dir() and not dead.exists() and not mine.exists()


def test_run_task_fails_fast_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    # A run that dies while its env is built: the progress line was shown, the stale partial of
    # a killed run beside it is gone, and neither a partial nor the run folder is left.
    import physflow.run.runner as runner
    from physflow.run.config import validate_config

    class SetupFailed(RuntimeError):
        pass

    def no_env(cfg, **kwargs):
        raise SetupFailed("no env")

    monkeypatch.setattr(runner, "make_env", no_env)
    cfg = validate_config({"task": "PhysflowPlaceCup-v1"})
    final = tmp_path / "runs" / "one"
    stale = _run(partial_folder(final, _dead_pid()))
    with pytest.raises(SetupFailed):
        runner.run_task(cfg, out_dir=final)
    err = capsys.readouterr().err
    assert "physflow: building the PhysflowPlaceCup-v1 scene with the panda (30-45 s on a CPU) ..." in err
    assert not stale.exists() and list((tmp_path / "runs").iterdir()) == []


def test_run_task_checks_the_folder_before_building_the_env(tmp_path, monkeypatch):
    import physflow.run.runner as runner
    from physflow.run.config import validate_config

    monkeypatch.setattr(runner, "make_env", lambda cfg, **kw: pytest.fail("the env was built"))
    final = _run(tmp_path / "run")
    before = snapshot(tmp_path)
    with pytest.raises(RunFolderError, match="holds an earlier run"):
        runner.run_task(validate_config({"task": "PhysflowPlaceCup-v1"}), out_dir=final)
    assert snapshot(tmp_path) == before


def test_an_unwritable_parent_is_a_run_folder_error(tmp_path, monkeypatch):
    import pathlib

    import physflow.run.runner as runner
    from physflow.run.config import validate_config

    real_mkdir = pathlib.Path.mkdir

    def full_disk(self, *args, **kwargs):
        if ".partial-" in self.name:
            raise OSError(28, "No space left on device", str(self))
        return real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(pathlib.Path, "mkdir", full_disk)
    with pytest.raises(RunFolderError, match=r"run: cannot be written \(No space left on device: .*\.run\.partial-"):
        runner.run_task(validate_config({"task": "PhysflowPlaceCup-v1"}), out_dir=tmp_path / "run")
    assert list(tmp_path.iterdir()) == []
