"""`physflow eval`'s trial identity (serial path, cheap runner): a changed config, a corrupt or
foreign results.json and two configs of one task x robot each give the right trials, said in
one line each; the summary files are written atomically."""

import json
import shutil

import numpy as np
import pytest

from physflow.run.config import load_config
from physflow.run.evaluate import EvalInputError, evaluate, trial_folder

from eval_runners import CheapRunner, expected_success

CUP = "task: PhysflowPlaceCup-v1\nrobot: panda\nflow: {candidates: CANDIDATES}\n"


def _config(tmp_path, name="cup.yaml", candidates=1):
    path = tmp_path / name
    path.write_text(CUP.replace("CANDIDATES", str(candidates)))
    return load_config(path)


def _names(out):
    return sorted(p.name for p in (out / "runs").iterdir())


def test_changed_config_is_rerun_and_said(tmp_path):
    out = tmp_path / "eval"
    old = _config(tmp_path, candidates=1)
    evaluate([old], trials=2, out_dir=out, show_progress=False, runner=CheapRunner())
    new = _config(tmp_path, candidates=2)  # the same file, edited
    report = evaluate([new], trials=2, out_dir=out, show_progress=False, runner=CheapRunner())
    assert [t["skipped"] for t in report.trials] == [False, False]
    assert [t["success"] for t in report.trials] == [expected_success(new.with_overrides(seed=s)) for s in (0, 1)]
    assert len(report.notes) == 2
    for seed, line in enumerate(report.notes):
        assert line.startswith(f"PlaceCup_panda seed {seed}: config changed since runs/{trial_folder(out, old, seed).name}")
        assert "flow.candidates: 1 (stored) != 2" in line
    # the old runs stay (nothing the user did not ask to is deleted) but are not counted
    assert _names(out) == sorted([trial_folder(out, c, s).name for c in (old, new) for s in (0, 1)])
    assert len(json.loads((out / "summary.json").read_text())) == 2


def test_corrupt_results_are_rerun_and_named(tmp_path):
    out = tmp_path / "eval"
    cfg = _config(tmp_path)
    evaluate([cfg], trials=2, out_dir=out, show_progress=False, runner=CheapRunner())
    broken = trial_folder(out, cfg, 1) / "results.json"
    broken.write_text('{"task": "PhysflowPlaceCup-v1", "succ')
    report = evaluate([cfg], trials=2, out_dir=out, show_progress=False, runner=CheapRunner())
    assert [t["skipped"] for t in report.trials] == [True, False]
    assert report.notes == [f"runs/{broken.parent.name}/results.json: unreadable (JSONDecodeError: "
                            f"Unterminated string starting at: line 1 column 33 (char 32)); running "
                            f"PlaceCup_panda seed 1 again"]
    assert json.loads(broken.read_text())["seed"] == 1  # rewritten whole


def test_results_of_another_config_in_the_folder_are_rerun(tmp_path):
    out = tmp_path / "eval"
    cfg, other = _config(tmp_path, "a.yaml", 1), _config(tmp_path, "b.yaml", 3)
    evaluate([cfg, other], trials=1, out_dir=out, show_progress=False, runner=CheapRunner())
    mine, theirs = trial_folder(out, cfg, 0), trial_folder(out, other, 0)
    shutil.rmtree(mine)
    shutil.copytree(theirs, mine)  # a folder with the right name and another config's results
    report = evaluate([cfg], trials=1, out_dir=out, show_progress=False, runner=CheapRunner())
    assert report.trials[0]["skipped"] is False
    assert report.notes == [f"runs/{mine.name}/results.json is of another config (flow.candidates: 3 (stored) "
                            f"!= 1); running PlaceCup_panda seed 0 again"]
    assert json.loads((mine / "results.json").read_text())["config"]["flow"]["candidates"] == 1


def test_two_configs_of_one_task_robot_keep_apart(tmp_path):
    out = tmp_path / "eval"
    a, b = _config(tmp_path, "cup_a.yaml", 1), _config(tmp_path, "cup_b.yaml", 2)
    report = evaluate([a, b], trials=3, out_dir=out, show_progress=False, runner=CheapRunner())
    assert len(_names(out)) == 6 and len(report.trials) == 6
    for cfg, label in ((a, "cup_a"), (b, "cup_b")):
        wins = sum(expected_success(cfg.with_overrides(seed=s)) for s in range(3))
        assert f"| PlaceCup ({label}) | {wins}/3 ({100 * wins / 3:.0f} %) |" in report.text
    # a rerun reads all six back, each once
    again = evaluate([a, b], trials=3, out_dir=out, show_progress=False, runner=CheapRunner())
    assert [t["skipped"] for t in again.trials] == [True] * 6
    assert [(t["config"], t["seed"]) for t in again.trials] == [(c, s) for c in ("cup_a", "cup_b") for s in range(3)]


def test_the_same_config_twice_is_refused_before_any_work(tmp_path):
    a, b = _config(tmp_path, "a.yaml", 2), _config(tmp_path, "b.yaml", 2)
    with pytest.raises(EvalInputError, match=r"^a and b are the same config; give it once$"):
        evaluate([a, b], trials=1, out_dir=tmp_path / "eval", show_progress=False, runner=CheapRunner())
    assert not (tmp_path / "eval").exists()


def test_summary_files_are_replaced_atomically(tmp_path, monkeypatch):
    import matplotlib.figure

    out = tmp_path / "eval"
    cfg = _config(tmp_path)
    evaluate([cfg], trials=1, out_dir=out, show_progress=False, runner=CheapRunner())
    before = {name: (out / name).read_bytes() for name in ("summary.md", "summary.json", "failures.png")}

    def half_written(self, path, **kwargs):
        open(path, "wb").write(b"\x89PNG half")
        raise OSError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", half_written)
    with pytest.raises(OSError, match="disk full"):
        evaluate([cfg], trials=2, out_dir=out, show_progress=False, runner=CheapRunner())
    assert (out / "failures.png").read_bytes() == before["failures.png"]  # the old plot, whole
    assert len(json.loads((out / "summary.json").read_text())) == 2  # written before the plot failed
    assert sorted(p.name for p in out.iterdir()) == ["failures.png", "runs", "summary.json", "summary.md"]


def test_folders_of_the_layout_without_config_ids_are_said_not_read(tmp_path):
    out = tmp_path / "eval"
    cfg = _config(tmp_path)
    evaluate([cfg], trials=1, out_dir=out, show_progress=False, runner=CheapRunner())
    new = trial_folder(out, cfg, 0)
    legacy = out / "runs" / "PlaceCup_panda_seed0"
    new.rename(legacy)
    report = evaluate([cfg], trials=1, out_dir=out, show_progress=False, runner=CheapRunner())
    assert report.trials[0]["skipped"] is False
    assert report.notes == [f"PlaceCup_panda seed 0: runs/PlaceCup_panda_seed0 is of the layout without config ids; "
                            f"not read back, running the trial into runs/{new.name}"]
    assert legacy.is_dir() and new.is_dir()


def test_a_changed_flow_file_gives_new_trials(tmp_path):
    out = tmp_path / "eval"
    keyframes = tmp_path / "keyframes.npy"
    poses = np.tile(np.eye(4), (2, 1, 1))
    np.save(keyframes, poses)
    (tmp_path / "cup.yaml").write_text(CUP.replace("CANDIDATES", "1") + "goal: {keyframes: keyframes.npy}\n")
    before = load_config(tmp_path / "cup.yaml")
    evaluate([before], trials=1, out_dir=out, show_progress=False, runner=CheapRunner())
    old = trial_folder(out, before, 0)  # the id reads the file's content: take it before the edit
    poses[1, :3, 3] = (0.0, 0.0, 0.1)
    np.save(keyframes, poses)  # same name, other content
    after = load_config(tmp_path / "cup.yaml")
    assert trial_folder(out, after, 0) != old and old.is_dir()
    report = evaluate([after], trials=1, out_dir=out, show_progress=False, runner=CheapRunner())
    assert report.trials[0]["skipped"] is False
    assert report.notes == [f"PlaceCup_panda seed 0: config changed since runs/{old.name} "
                            "(an input file's content); running it under the new config"]
