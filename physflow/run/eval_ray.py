"""Trials as Ray tasks: on a local Ray instance started in this process, or on a Ray cluster.

Each trial is one task declaring ``cpus_per_trial`` CPUs (and ``gpus_per_trial`` GPUs). A task
runs its trial in a scratch folder of its own machine and returns the run folder's files as
bytes; the driver writes them into ``OUT/runs/`` (a hidden sibling renamed into place), so a
cluster run leaves the same folders as a local one and no worker needs the driver's disk. A
config's input files (``flow.file``, ``goal.keyframes``) are read where the trial runs: on a
cluster they must be at the same path on every node (a node without them gives an ``error``
trial naming the file and the node).

A worker that dies mid-trial (killed, out of memory, its node lost, or the task raising past
the runner) sends nothing back, so it leaves no run folder; its trial is submitted once more,
and if that dies too it is recorded as an ``error`` trial with Ray's reason. The scratch folders
of dead workers are removed by the next task on their machine (and by the driver on its own).
An exception raised by the runner is the trial's ``error`` outcome, as on the serial path.
On Ctrl-C (or any exception in the driver) every outstanding task is cancelled; only trials
whose files had all come back are in ``OUT/runs``.

This module imports Ray; ``physflow.run.evaluate`` imports it only for a parallel evaluation.
"""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import ray

from physflow.run.eval_folders import SCRATCH_PREFIX, clean_dead_scratch, read_folder, write_folder
from physflow.run.eval_trials import EvalInputError, Trial, error_outcome, run_trial


@dataclass(frozen=True)
class RaySettings:
    """How a parallel evaluation runs.

    workers: trials at once (None: as many as the cluster's CPUs take when it starts, this
    machine's for a local instance). address: None for a local instance started here (``workers x cpus_per_trial``
    CPUs), ``"auto"`` or ``"HOST:PORT"`` for a running cluster. runtime_env: Ray's (e.g.
    ``{"env_vars": {"PYTHONPATH": ...}}`` where a custom runner's module must be importable).
    object_store_mb: the local instance's object store [MiB]. scratch_dir: where tasks write
    their trial before sending it back (None: the worker's temporary folder).
    """

    workers: int | None = None
    address: str | None = None
    cpus_per_trial: float = 1.0
    gpus_per_trial: float = 0.0
    runtime_env: dict | None = None
    object_store_mb: int = 512
    scratch_dir: str | None = None

    def __post_init__(self) -> None:
        if self.workers is not None and (isinstance(self.workers, bool) or self.workers < 1):
            raise ValueError(f"RaySettings: workers must be >= 1 or None, got {self.workers}")
        if self.cpus_per_trial <= 0 or self.gpus_per_trial < 0:
            raise ValueError(f"RaySettings: cpus_per_trial must be > 0 and gpus_per_trial >= 0, got "
                             f"{self.cpus_per_trial} and {self.gpus_per_trial}")

    @property
    def local_cpus(self) -> int:
        """CPUs of the local instance: workers x cpus_per_trial (workers None: this machine's)."""
        if self.workers is None:
            return os.cpu_count() or 1
        return max(1, round(self.workers * self.cpus_per_trial))


def _missing_input(trial: Trial) -> str | None:
    """The config's input file this machine lacks, as an error message (None: all there)."""
    for key in ("flow.file", "goal.keyframes"):
        section, name = key.split(".")
        path = getattr(getattr(trial.cfg, section), name)
        if path is not None and not Path(path).is_file():
            return (f"FileNotFoundError: {key} {path} is not on node {socket.gethostname()}; a config's input "
                    "files must be at the same path on every node")
    return None


def trial_task(trial: Trial, runner, scratch_dir: str | None) -> dict:
    """Run one trial on a worker; its outcome and, if it wrote one, its run folder's files."""
    missing = _missing_input(trial)
    if missing is not None:
        return {"outcome": error_outcome(trial, missing, None), "dirs": [], "files": []}
    root = Path(scratch_dir or tempfile.gettempdir())
    root.mkdir(parents=True, exist_ok=True)
    clean_dead_scratch(root)
    scratch = Path(tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-", dir=root))
    try:
        folder = scratch / trial.folder.name
        entry = run_trial(trial, folder, runner)
        dirs, files = read_folder(folder) if (folder / "results.json").is_file() else ([], [])
        return {"outcome": entry, "dirs": dirs, "files": files}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _check_reachable(address: str) -> None:
    """Fail fast where nothing listens at ``HOST:PORT`` (Ray itself retries for minutes)."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        return  # "auto", "ray://..." and the like: Ray's to resolve
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
    except OSError as err:
        raise ConnectionError(f"nothing answers at {address} ({err})") from None


def _connect(settings: RaySettings) -> bool:
    """Start or join Ray; True if this call started it (and so shuts it down)."""
    if ray.is_initialized():
        return False
    common = dict(runtime_env=settings.runtime_env, log_to_driver=False, configure_logging=True,
                  logging_level="warning")
    if settings.address is not None:
        _check_reachable(settings.address)
        ray.init(address=settings.address, **common)
    else:
        # "local": a new instance even where RAY_ADDRESS is set or `ray start` runs on this machine
        ray.init(address="local", num_cpus=settings.local_cpus,
                 num_gpus=None if settings.gpus_per_trial > 0 else 0, include_dashboard=False,
                 object_store_memory=settings.object_store_mb * 1024 * 1024, **common)
    return True


def _slots(settings: RaySettings) -> int:
    """Trials in flight at once; refuses resources the cluster does not have."""
    have = ray.cluster_resources()
    for name, want in (("CPU", settings.cpus_per_trial), ("GPU", settings.gpus_per_trial)):
        if want > 0 and have.get(name, 0) < want:
            raise EvalInputError(f"each trial asks for {want:g} {name}, the Ray cluster has {have.get(name, 0):g}")
    if settings.workers is not None:
        return settings.workers
    return max(1, int(have.get("CPU", 1) // settings.cpus_per_trial))


def _failure(err: Exception) -> str:
    """``the worker died (WorkerCrashedError: ...)`` or, for a task that raised past the runner,
    ``the task raised (...)``: Ray's error in one line."""
    lines = [line for line in str(err).strip().splitlines() if line.strip()]
    what = "the task raised" if isinstance(err, ray.exceptions.RayTaskError) else "the worker died"
    return f"{what} ({type(err).__name__}: {lines[-1 if what == 'the task raised' else 0] if lines else ''})"


def run_on_ray(trials: list[Trial], runner, settings: RaySettings, progress) -> dict[int, dict]:
    """Run ``trials`` as Ray tasks; their outcomes by position in ``trials``, the files of each
    finished one written to its folder as it arrives. ``progress``: an ``EvalProgress``."""
    started_here = _connect(settings)
    task = ray.remote(trial_task).options(num_cpus=settings.cpus_per_trial, num_gpus=settings.gpus_per_trial,
                                          max_retries=0)
    outcomes: dict[int, dict] = {}
    in_flight: dict = {}
    try:
        slots = _slots(settings)
        queue = deque((i, 0) for i in range(len(trials)))

        def submit(i: int, attempt: int) -> None:
            in_flight[task.remote(trials[i], runner, settings.scratch_dir)] = (i, attempt)

        while queue or in_flight:
            while queue and len(in_flight) < slots:
                i, attempt = queue.popleft()
                submit(i, attempt)
                if attempt == 0:
                    progress.started()
            ready, _ = ray.wait(list(in_flight), num_returns=1)
            i, attempt = in_flight.pop(ready[0])
            trial = trials[i]
            try:
                payload = ray.get(ready[0])
            except ray.exceptions.RayError as err:
                if attempt == 0:
                    progress.note(f"{trial.describe()}: {_failure(err)}; trying it once more")
                    queue.appendleft((i, 1))
                    continue
                entry = error_outcome(trial, f"failed twice on Ray: {_failure(err)}", None)
            else:
                if payload["files"]:
                    write_folder(trial.folder, payload["dirs"], payload["files"])
                entry = payload["outcome"]
            outcomes[i] = entry
            progress.finished(entry, trial.describe())
    except BaseException:
        for ref in in_flight:
            ray.cancel(ref, force=True)
        if in_flight:  # until their workers are gone, so that their scratch folders can go too
            ray.wait(list(in_flight), num_returns=len(in_flight), timeout=10)
        raise
    finally:
        if started_here:
            ray.shutdown()
        clean_dead_scratch(Path(settings.scratch_dir or tempfile.gettempdir()))
    return outcomes
