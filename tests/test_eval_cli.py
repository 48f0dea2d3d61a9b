"""`physflow eval` through the CLI: bad requests are one line with exit code 2 and write nothing;
a crashed trial makes the exit code 1; --set sweeps give the grid; the serial path imports no Ray."""

import json
import subprocess
import sys

import pytest

import physflow.run.runner as runner_module
from physflow.cli import main
from physflow.run.config import load_config
from physflow.run.eval_sweep import SweepError, parse_set, parse_sets

from eval_runners import TESTS_DIR, CheapRunner, expected_success

CUP = "task: PhysflowPlaceCup-v1\nrobot: panda\nflow: {candidates: 1}\n"


@pytest.fixture
def cup(tmp_path):
    path = tmp_path / "cup.yaml"
    path.write_text(CUP)
    return path


BAD = [
    (["--trials", "0"], "--trials must be a whole number >= 1, got 0"),
    (["--trials", "-3"], "--trials must be a whole number >= 1, got -3"),
    (["--first-seed", "-1"], "--first-seed must be a whole number >= 0, got -1"),
    (["--workers", "0"], "--workers must be >= 1, got 0"),
    (["--workers", "2", "--cpus-per-trial", "0"], "--cpus-per-trial must be > 0 and --gpus-per-trial >= 0, got 0 and 0"),
    (["--ray-address", " "], "--ray-address is empty (use auto or HOST:PORT)"),
    (["--set", "flow.candidates"], "--set flow.candidates: expected KEY=V1,V2,..."),
    (["--set", "flow.candidates="], "--set flow.candidates=: empty value"),
    (["--set", "flow.candidates=1,,2"], "--set flow.candidates=1,,2: empty value"),
    (["--set", "flow.candidates=1,1"], "--set flow.candidates: value '1' given twice"),
    (["--set", "seed=1,2"], "--set seed: not a sweep key (trial seeds are set with --first-seed and --trials)"),
    (["--set", "output_dir=a"], "--set output_dir: not a sweep key (the evaluation writes its runs under --out)"),
    (["--set", "flow.candidates=1", "--set", "flow.candidates=2"],
     "--set flow.candidates: given twice; list its values in one --set flow.candidates=V1,V2"),
    (["--set", "robot=panda", "--robot", "panda"], "--set robot: conflicts with --robot; give one of them"),
    (["--set", "flow.candidats=2"], "--set flow.candidats=2: CFG: flow.candidats: unknown key"),
    (["--set", "flow.candidates=0"],
     "--set flow.candidates=0: CFG: flow.candidates: Input should be greater than or equal to 1 (got 0)"),
    (["--set", "flow.candidates=two"],
     "--set flow.candidates=two: CFG: flow.candidates: Input should be a valid integer (got 'two')"),
    (["--set", "seed.x=1"], "--set seed.x: seed is a value, not a section"),
    (["--set", "camera.width.x=1"], "--set camera.width.x: camera.width is a value, not a section"),
    (["--set", "robot=walle"], "--set robot=walle: CFG: robot: Value error, unknown robot 'walle'"),
    (["--set", "flow.implausible=[jump"], "--set flow.implausible: value '[jump' is not valid YAML"),
]


@pytest.mark.parametrize("extra, message", BAD, ids=[" ".join(b[0]) for b in BAD])
def test_bad_request_is_one_line_exit_2_and_writes_nothing(cup, tmp_path, capsys, monkeypatch, extra, message):
    def never(*args, **kwargs):
        raise AssertionError("a trial ran")

    monkeypatch.setattr(runner_module, "run_task", never)
    out = tmp_path / "eval"
    code = main(["eval", str(cup), "--out", str(out), "--no-progress"] + extra)
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1, err
    assert err.startswith("physflow eval: error: " + message.replace("CFG", str(cup))), err
    assert not out.exists()


def test_out_blocked_by_a_file(cup, tmp_path, capsys):
    out = tmp_path / "eval"
    out.write_text("mine")
    assert main(["eval", str(cup), "--out", str(out), "--no-progress"]) == 2
    assert capsys.readouterr().err.startswith(f"physflow eval: error: --out {out}: cannot be made a folder (")
    assert out.read_text() == "mine"


def test_exit_code_1_when_a_trial_crashed_else_0(cup, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(runner_module, "run_task", CheapRunner(raise_seeds={1}))
    out = tmp_path / "eval"
    assert main(["eval", str(cup), "--trials", "3", "--out", str(out), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "[2/3] PlaceCup_panda seed 1: error: RuntimeError: planned failure at seed 1" in err
    assert "1 of 3 trials crashed" in err
    saved = json.loads((out / "summary.json").read_text())
    assert [t["failure_class"] == "error" for t in saved] == [False, True, False]
    monkeypatch.setattr(runner_module, "run_task", CheapRunner())
    assert main(["eval", str(cup), "--trials", "3", "--out", str(out), "--no-progress"]) == 0  # the crash rerun
    assert [t["skipped"] for t in json.loads((out / "summary.json").read_text())] == [True, False, True]


def test_sweep_over_two_values_gives_the_grid(cup, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(runner_module, "run_task", CheapRunner())
    out = tmp_path / "eval"
    assert main(["eval", str(cup), "--trials", "4", "--set", "flow.candidates=1,2", "--out", str(out),
                 "--no-progress"]) == 0
    saved = json.loads((out / "summary.json").read_text())
    assert [(t["sweep"], t["seed"]) for t in saved] == [({"flow.candidates": v}, s) for v in (1, 2) for s in range(4)]
    assert len({t["folder"] for t in saved}) == 8
    base = load_config(cup)
    text = (out / "summary.md").read_text()
    assert "pooled over flow.candidates" in text
    for v in (1, 2):
        wins = sum(expected_success(base.model_copy(update={"seed": s, "flow": base.flow.model_copy(
            update={"candidates": v})})) for s in range(4))
        assert f"| {v}               | {wins}/4 ({100 * wins / 4:.0f} %)" in text
        for t in saved:
            if t["sweep"]["flow.candidates"] == v:
                stored = json.loads((out / t["folder"] / "results.json").read_text())
                assert stored["config"]["flow"]["candidates"] == v and stored["seed"] == t["seed"]


def test_parse_set_reads_values_as_yaml():
    assert parse_set("flow.candidates=1,3") == ("flow.candidates", (1, 3))
    assert parse_set("flow.implausible=[jump,wrong_way],[]") == ("flow.implausible", (("jump", "wrong_way"), ()))
    assert parse_set('instruction="a, b",c') == ("instruction", ("a, b", "c"))
    assert parse_set("rigid.checkpoint_at=0.5,null") == ("rigid.checkpoint_at", (0.5, None))
    assert parse_set("x=1,true") == ("x", (1, True))  # equal in Python, different values
    assert [k for k, _ in parse_sets(["a=1", "b=2,3"])] == ["a", "b"]
    with pytest.raises(SweepError):
        parse_set("=1")


def test_serial_eval_never_imports_ray(cup, tmp_path):
    script = (f"import sys; sys.path.insert(0, {TESTS_DIR!r})\n"
              "from eval_runners import CheapRunner\n"
              "import physflow.run.runner as r; r.run_task = CheapRunner()\n"
              "from physflow.cli import main\n"
              f"code = main(['eval', {str(cup)!r}, '--trials', '2', '--workers', '1', '--out', {str(tmp_path / 'e')!r}])\n"
              "assert code == 0, code\n"
              "assert 'ray' not in sys.modules, 'ray was imported'\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(json.loads((tmp_path / "e" / "summary.json").read_text())) == 2


def test_ray_address_where_nothing_listens_is_exit_2(cup, tmp_path, capsys, monkeypatch):
    import socket

    monkeypatch.setattr(runner_module, "run_task", CheapRunner())
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # free once closed: nothing listens there
    out = tmp_path / "eval"
    code = main(["eval", str(cup), "--ray-address", f"127.0.0.1:{port}", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"physflow eval: error: --ray-address 127.0.0.1:{port}: nothing answers at "
                          f"127.0.0.1:{port} ([Errno 111] Connection refused)"), err
    assert list(out.iterdir()) == []
