"""`physflow eval` on Ray gives what the serial path gives: --workers 2 on a local instance started
by the evaluation (the same summary.md / summary.json / failures.png and run folders, byte for
byte), and a short evaluation against a cluster started with `ray start --head` on 127.0.0.1."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from physflow.run.config import load_config
from physflow.run.eval_ray import RaySettings
from physflow.run.eval_sweep import parse_sets
from physflow.run.evaluate import evaluate

from eval_runners import RUNTIME_ENV, CheapRunner, expected_success

CONFIGS = {"cup.yaml": "task: PhysflowPlaceCup-v1\nrobot: panda\nflow: {candidates: 1}\n",
           "drawer.yaml": "task: PhysflowOpenDrawer-v1\nrobot: spot_arm\nflow: {candidates: 2}\n"}


def _configs(tmp_path):
    out = []
    for name, text in CONFIGS.items():
        (tmp_path / name).write_text(text)
        out.append(load_config(tmp_path / name))
    return out


def _tree(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): (p.read_bytes() if p.is_file() else None)
            for p in sorted(folder.rglob("*"))}


@pytest.mark.slow
def test_workers_2_gives_the_serial_outputs_byte_for_byte(tmp_path):
    configs = _configs(tmp_path)
    sweep = parse_sets(["rigid.follow_steps=100,120"])
    serial = evaluate(configs, trials=3, out_dir=tmp_path / "serial", sweep=sweep, show_progress=False,
                      runner=CheapRunner(raise_seeds={2}))
    scratch = tmp_path / "scratch"
    ray_run = evaluate(configs, trials=3, out_dir=tmp_path / "ray", sweep=sweep, show_progress=False,
                       runner=CheapRunner(raise_seeds={2}),
                       parallel=RaySettings(workers=2, runtime_env=RUNTIME_ENV, object_store_mb=100,
                                            scratch_dir=str(scratch)))
    assert len(serial.trials) == 12
    for cfg in configs:
        for s in range(3):
            entries = [t for t in serial.trials if t["task"] == cfg.task and t["seed"] == s]
            assert len(entries) == 2
            want = "error" if s == 2 else (None if expected_success(cfg.with_overrides(seed=s)) else "?")
            assert all((t["failure_class"] == "error") == (want == "error") for t in entries)
            assert all(t["success"] == (want is None) for t in entries)
    for name in ("summary.md", "summary.json", "failures.png"):
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "serial" / name).read_bytes(), name
    a, b = _tree(tmp_path / "serial" / "runs"), _tree(tmp_path / "ray" / "runs")
    assert len([k for k in a if k.endswith("results.json")]) == 8  # seeds 0, 1 x 2 configs x 2 values
    assert a == b
    assert list(scratch.iterdir()) == []  # the workers' scratch folders are gone
    assert ray_run.errors == serial.errors == 4


def _free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# Ray swaps a loopback address for the machine's own unless it is told this is no multi-node
# cluster; the token in ~/.ray is used only when the driver asks for token auth itself.
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_AUTH_MODE": "token"}


def _start_head(port: int, temp: str) -> subprocess.Popen:
    """``ray start --head --block`` on 127.0.0.1 in its own process group; returns once it runs."""
    cmd = [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", "--node-ip-address",
           "127.0.0.1", "--port", str(port), "--num-cpus", "2", "--include-dashboard", "false",
           "--object-store-memory", str(100 * 1024 * 1024), "--temp-dir", temp, "--disable-usage-stats",
           "--dashboard-agent-listen-port", str(_free_port()), "--metrics-export-port", str(_free_port())]
    env = dict(os.environ, **LOOPBACK_ENV, PYTHONPATH=RUNTIME_ENV["env_vars"]["PYTHONPATH"])  # workers import eval_runners
    head = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            start_new_session=True)
    lines, started = [], threading.Event()

    def read():
        for line in head.stdout:
            lines.append(line)
            if "Ray runtime started" in line:
                started.set()

    threading.Thread(target=read, daemon=True).start()
    deadline = time.time() + 180
    while not started.wait(1) and head.poll() is None and time.time() < deadline:
        pass
    if not started.is_set():
        _stop_head(head)
        raise AssertionError("ray start failed:\n" + "".join(lines)[-3000:])
    return head


def _stop_head(head: subprocess.Popen) -> None:
    """SIGTERM to the head's process group (only what the test started), SIGKILL if it lingers."""
    try:
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(60)
    except ProcessLookupError:
        return
    except subprocess.TimeoutExpired:
        pass
    deadline = time.time() + 30
    while time.time() < deadline:
        try:
            os.killpg(head.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.5)
    os.killpg(head.pid, signal.SIGKILL)


@pytest.mark.slow
def test_physflow_eval_ray_address_on_a_cluster_started_with_ray_start(tmp_path):
    cfg_path = tmp_path / "cup.yaml"
    cfg_path.write_text(CONFIGS["cup.yaml"])
    port, out = _free_port(), tmp_path / "eval"
    temp = tempfile.mkdtemp(prefix="pfray")  # short: Ray's socket paths must stay under 108 bytes
    head = _start_head(port, temp)
    try:
        driver = (f"import sys; sys.path.insert(0, {RUNTIME_ENV['env_vars']['PYTHONPATH']!r})\n"
                  "from eval_runners import CheapRunner\n"
                  "import physflow.run.runner as r; r.run_task = CheapRunner()\n"
                  "from physflow.cli import main\n"
                  f"sys.exit(main(['eval', {str(cfg_path)!r}, '--trials', '3', '--no-progress', "
                  f"'--ray-address', '127.0.0.1:{port}', '--out', {str(out)!r}]))\n")
        done = subprocess.run([sys.executable, "-c", driver], capture_output=True, text=True, timeout=300,
                              env=dict(os.environ, **LOOPBACK_ENV))
    finally:
        _stop_head(head)
        shutil.rmtree(temp, ignore_errors=True)
    assert done.returncode == 0, done.stderr[-3000:]
    cfg = load_config(cfg_path)
    saved = json.loads((out / "summary.json").read_text())
    assert [t["success"] for t in saved] == [expected_success(cfg.with_overrides(seed=s)) for s in range(3)]
    for t in saved:
        stored = json.loads((out / t["folder"] / "results.json").read_text())
        assert stored["seed"] == t["seed"] and (out / t["folder"] / "video.mp4").stat().st_size == 5000
    assert "[3/3] PlaceCup_panda seed" in done.stderr  # one line per finished trial, in finishing order
    assert all(f"PlaceCup_panda seed {s}: " in done.stderr for s in range(3))


@pytest.mark.slow
def test_trials_asking_for_a_gpu_the_machine_lacks_are_refused(tmp_path, capsys, monkeypatch):
    import physflow.run.runner as runner_module
    from physflow.cli import main

    import ray

    if ray.is_initialized() or shutil.which("nvidia-smi"):
        pytest.skip("needs a fresh local Ray instance on a machine without a GPU")
    monkeypatch.setattr(runner_module, "run_task", CheapRunner())
    (tmp_path / "cup.yaml").write_text(CONFIGS["cup.yaml"])
    out = tmp_path / "eval"
    code = main(["eval", str(tmp_path / "cup.yaml"), "--workers", "2", "--gpus-per-trial", "1", "--out", str(out),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "physflow eval: error: each trial asks for 1 GPU, the Ray cluster has 0\n" in err, err
    assert list(out.iterdir()) == []  # no trial ran
