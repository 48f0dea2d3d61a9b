"""Failures of a Ray evaluation: a worker that dies mid-trial is retried once, then recorded as an
``error`` trial, and leaves no run folder; Ctrl-C cancels what is running, keeps only complete
runs, and a rerun finishes the evaluation with no trial lost or counted twice."""

import json
import time

import pytest

import physflow.run.eval_progress as progress_module
from physflow.run.config import load_config
from physflow.run.eval_ray import RaySettings
from physflow.run.evaluate import evaluate

from eval_runners import RUNTIME_ENV, CheapRunner, expected_success

CUP = "task: PhysflowPlaceCup-v1\nrobot: panda\nflow: {candidates: 1}\n"


@pytest.fixture(scope="module")
def local_ray():
    """One small local Ray instance for this file's evaluations (they use it, not start one)."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 1024 * 1024, log_to_driver=False,
             runtime_env=RUNTIME_ENV)
    yield
    ray.shutdown()


@pytest.fixture
def cup(tmp_path):
    (tmp_path / "cup.yaml").write_text(CUP)
    return load_config(tmp_path / "cup.yaml")


def _hidden(folder):
    return [p.name for p in folder.rglob(".*")]


@pytest.mark.slow
@pytest.mark.parametrize("die, said", [("exit", "the worker died (WorkerCrashedError: "),
                                       ("raise", "the worker died (WorkerCrashedError: "),
                                       ("abort", "the task raised (RayTaskError(Abort): eval_runners.Abort: abort at seed ")])
def test_dead_worker_is_retried_once_then_recorded(local_ray, cup, tmp_path, die, said):
    scratch, out = tmp_path / "scratch", tmp_path / "eval"
    # seed 1's worker dies every time, seed 2's only on the first attempt
    runner = CheapRunner(die_seeds={1}, die_once_seeds={2}, once_dir=tmp_path / "marks", die=die)
    report = evaluate([cup], trials=3, out_dir=out, show_progress=False, runner=runner,
                      parallel=RaySettings(workers=2, scratch_dir=str(scratch)))
    by_seed = {t["seed"]: t for t in report.trials}
    assert [t["seed"] for t in report.trials] == [0, 1, 2]
    assert by_seed[1]["failure_class"] == "error" and by_seed[1]["success"] is False
    assert by_seed[1]["error"].startswith("failed twice on Ray: " + said), by_seed[1]["error"]
    for s in (0, 2):
        assert by_seed[s]["success"] == expected_success(cup.with_overrides(seed=s))
        assert by_seed[s]["failure_class"] != "error"
    for s in (1, 2):  # one retry each
        assert [n.startswith(f"PlaceCup_panda seed {s}: {said}") for n in report.notes].count(True) == 1, report.notes
    assert len(report.notes) == 2
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(
        by_seed[s]["folder"].removeprefix("runs/") for s in (0, 2))
    assert _hidden(out) == [] and list(scratch.iterdir()) == []  # no partial folder anywhere
    assert report.errors == 1
    saved = json.loads((out / "summary.json").read_text())
    assert [t["failure_class"] == "error" for t in saved] == [False, True, False]


@pytest.mark.slow
def test_interrupted_ray_evaluation_resumes_without_loss_or_duplicates(local_ray, cup, tmp_path, monkeypatch):
    out, scratch = tmp_path / "eval", tmp_path / "scratch"
    settings = RaySettings(workers=2, scratch_dir=str(scratch))
    real_finished = progress_module.EvalProgress.finished

    def ctrl_c_after_two(self, entry, describe):
        real_finished(self, entry, describe)
        if self.done == 2:  # Ctrl-C while the driver collects results, two trials still running:
            raise KeyboardInterrupt  # what SIGINT raises in the main thread (a sent SIGINT once raised
            # nothing here on a loaded machine)

    monkeypatch.setattr(progress_module.EvalProgress, "finished", ctrl_c_after_two)
    started = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        evaluate([cup], trials=6, out_dir=out, show_progress=False, runner=CheapRunner(sleep=1.5), parallel=settings)
    assert time.perf_counter() - started < 60
    kept = sorted(p.name for p in (out / "runs").iterdir())
    assert len(kept) == 2  # the two running trials were cancelled, not written
    for name in kept:  # only complete runs
        data = json.loads((out / "runs" / name / "results.json").read_text())
        assert name.endswith(f"_seed{data['seed']}") and (out / "runs" / name / "video.mp4").stat().st_size == 5000
    assert _hidden(out) == [] and not (out / "summary.json").exists()
    stamps = {n: (out / "runs" / n / "results.json").stat().st_mtime_ns for n in kept}

    monkeypatch.setattr(progress_module.EvalProgress, "finished", real_finished)
    report = evaluate([cup], trials=6, out_dir=out, show_progress=False, runner=CheapRunner(), parallel=settings)
    assert [t["seed"] for t in report.trials] == list(range(6))  # each trial once
    assert sum(t["skipped"] for t in report.trials) == len(kept)
    assert [t["success"] for t in report.trials] == [expected_success(cup.with_overrides(seed=s)) for s in range(6)]
    assert {n: (out / "runs" / n / "results.json").stat().st_mtime_ns for n in kept} == stamps  # not rerun
    assert len(list((out / "runs").iterdir())) == 6 and _hidden(out) == [] and list(scratch.iterdir()) == []
    assert f"6 trials, {len(kept)} read back" in report.text
