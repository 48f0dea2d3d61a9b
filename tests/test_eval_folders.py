"""Run folders on disk for `physflow eval`: leftovers of dead processes are removed (only theirs),
and folders sent back by Ray workers are written whole or not at all."""

import os
import subprocess

import pytest

from physflow.run.eval_folders import clean_dead_partials, clean_dead_scratch, pid_alive, read_folder, write_folder
from physflow.run.config import validate_config
from physflow.run.evaluate import evaluate

from eval_runners import CheapRunner


def _dead_pid() -> int:
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


def test_pid_alive_tells_running_from_dead_and_zombie():
    assert pid_alive(os.getpid())
    assert not pid_alive(_dead_pid())
    child = subprocess.Popen(["true"])  # exits at once; a zombie until waited for
    while open(f"/proc/{child.pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z":
        pass
    assert not pid_alive(child.pid)
    child.wait()


def test_only_leftovers_of_dead_processes_are_removed(tmp_path):
    runs = tmp_path / "runs"
    dead, live = _dead_pid(), os.getpid()
    names = [f".A_seed0.partial-{dead}", f".A_seed1.old-{dead}", f".A_seed2.partial-{live}", "A_seed3",
             f"notes.partial-{dead}"]
    for name in names:
        (runs / name).mkdir(parents=True)
    assert clean_dead_partials(runs) == [f".A_seed0.partial-{dead}", f".A_seed1.old-{dead}"]
    assert sorted(p.name for p in runs.iterdir()) == sorted(names[2:])
    (tmp_path / "scratch" / f"physflow-trial-{dead}-x1").mkdir(parents=True)
    (tmp_path / "scratch" / f"physflow-trial-{live}-x2").mkdir()
    clean_dead_scratch(tmp_path / "scratch")
    assert [p.name for p in (tmp_path / "scratch").iterdir()] == [f"physflow-trial-{live}-x2"]


def test_evaluate_removes_a_killed_runs_partial_folder_and_says_so(tmp_path):
    out = tmp_path / "eval"
    dead = _dead_pid()
    (out / "runs" / f".PlaceCup_panda_x_seed0.partial-{dead}" / "images").mkdir(parents=True)
    report = evaluate([validate_config({"task": "PhysflowPlaceCup-v1"})], trials=1, out_dir=out,
                      show_progress=False, runner=CheapRunner())
    assert report.notes == [f"removed runs/.PlaceCup_panda_x_seed0.partial-{dead}, left by a run that was killed"]
    assert [p.name for p in (out / "runs").iterdir()] == [report.trials[0]["folder"].removeprefix("runs/")]


def test_a_folder_sent_as_bytes_is_written_whole(tmp_path):
    source = tmp_path / "src"
    (source / "plots").mkdir(parents=True)
    (source / "images").mkdir()
    (source / "images" / "a.png").write_bytes(b"\x89PNG")
    (source / "results.json").write_text("{}")
    dirs, files = read_folder(source)
    assert dirs == ["images", "plots"] and files == [("images/a.png", b"\x89PNG"), ("results.json", b"{}")]
    final = tmp_path / "runs" / "T_seed0"
    final.mkdir(parents=True)
    (final / "stale.txt").write_text("old")  # a folder being rerun is replaced, not merged
    write_folder(final, dirs, files)
    assert read_folder(final) == (dirs, files)
    with pytest.raises(ValueError, match=r"T_seed0: refusing file '\.\./evil' outside the run folder"):
        write_folder(final, [], [("results.json", b"{}"), ("../evil", b"x")])
    assert read_folder(final) == (dirs, files) and not (tmp_path / "runs" / "evil").exists()
    assert sorted(p.name for p in final.parent.iterdir()) == ["T_seed0"]  # no partial left
