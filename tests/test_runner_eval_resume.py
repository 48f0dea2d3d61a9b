"""`physflow eval` interrupted during its second trial resumes: the finished trial is read back,
the interrupted one leaves nothing behind and is rerun, and the tables count both once."""

import json

import pytest

import physflow.run.runner as run_task_module
from physflow.run.config import load_config
from physflow.run.evaluate import evaluate, trial_folder

from test_runner_end_to_end import TINY_ROPE


@pytest.mark.slow
def test_eval_resumes_after_interrupt(tmp_path, monkeypatch):
    path = tmp_path / "rope.yaml"
    path.write_text(TINY_ROPE.replace("seed: 1", "seed: 0").replace("max_steps: 5", "max_steps: 2"))
    cfg = load_config(path)
    out = tmp_path / "eval"
    real_execute = run_task_module._execute
    calls = []

    def interrupt_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # Ctrl-C in the middle of trial 2's execution
        return real_execute(*args, **kwargs)

    monkeypatch.setattr(run_task_module, "_execute", interrupt_second)
    with pytest.raises(KeyboardInterrupt):
        evaluate([cfg], trials=2, out_dir=out, show_progress=False)
    first, second = trial_folder(out, cfg, 0), trial_folder(out, cfg, 1)
    assert (first / "results.json").is_file()
    assert sorted(p.name for p in (out / "runs").iterdir()) == [first.name]  # no half-written trial 2
    stamp = (first / "results.json").stat().st_mtime_ns

    monkeypatch.setattr(run_task_module, "_execute", real_execute)
    report = evaluate([cfg], trials=2, out_dir=out, show_progress=False)
    assert [(t["seed"], t["skipped"]) for t in report.trials] == [(0, True), (1, False)]
    assert (first / "results.json").stat().st_mtime_ns == stamp  # trial 1 was not rerun
    assert (second / "results.json").is_file()
    saved = json.loads((out / "summary.json").read_text())
    wins = sum(json.loads((trial_folder(out, cfg, s) / "results.json").read_text())["success"] for s in (0, 1))
    assert len(saved) == 2 and sum(t["success"] for t in saved) == wins
    failures = sum(t["failure_class"] is not None for t in saved)
    assert failures == 2 - wins
    assert f"| StraightenRope | {wins}/2 ({100 * wins / 2:.0f} %) |" in report.text
    assert "2 trials, 1 read back" in report.text
    assert (out / "failures.png").stat().st_size > 0
