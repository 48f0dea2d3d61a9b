"""A cheap stand-in for ``run_task`` in the evaluation tests, importable by Ray workers.

``CheapRunner`` writes a small run folder (results.json, an image, a "video", an empty plots/)
in milliseconds, through a hidden partial sibling renamed into place as the real runner does.
Its outcome is a closed form of the config and seed (``expected_success``), so a test knows every
trial's answer. It can also fail on purpose: raise from the runner (an ``error`` trial), or kill
its process mid-trial (``os._exit``) or raise past it (``SystemExit``), always or only the first
time (a marker file per trial in ``once_dir``).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

# Tests give Ray workers this folder on PYTHONPATH so that they import this module.
TESTS_DIR = str(Path(__file__).resolve().parent)
RUNTIME_ENV = {"env_vars": {"PYTHONPATH": TESTS_DIR}}


class Abort(BaseException):
    """Raised past ``run_trial``'s ``except Exception``: the task fails, the worker lives."""


def expected_success(cfg) -> bool:
    """The stand-in's verdict: success unless seed + flow.candidates is a multiple of 3."""
    return (cfg.seed + cfg.flow.candidates) % 3 != 0


def expected_failure(cfg) -> str | None:
    return None if expected_success(cfg) else ("grasp" if cfg.seed % 2 else "execution")


class CheapRunner:
    """``run_task(cfg, out_dir=..., show_progress=...)``-compatible.

    raise_seeds: seeds whose run raises ``RuntimeError`` (an ordinary trial error).
    die_seeds: seeds whose process dies mid-trial, every time, after writing part of the folder;
    die_once_seeds: the same on a trial's first attempt only (a marker file in ``once_dir``).
    die: ``exit`` (``os._exit(17)``), ``raise`` (``SystemExit``) or ``abort`` (a ``BaseException``
    that is no ``Exception``, so it passes the evaluation's per-trial handler and fails the task).
    sleep: seconds each trial takes.
    """

    def __init__(self, *, raise_seeds=(), die_seeds=(), die_once_seeds=(), once_dir=None, die: str = "exit",
                 sleep: float = 0.0):
        self.raise_seeds, self.die_seeds, self.die_once_seeds = set(raise_seeds), set(die_seeds), set(die_once_seeds)
        self.die, self.once_dir, self.sleep = die, once_dir, float(sleep)

    def _dies(self, cfg) -> bool:
        if cfg.seed in self.die_seeds:
            return True
        if cfg.seed not in self.die_once_seeds:
            return False
        marker = Path(self.once_dir) / f"{cfg.name}_{cfg.flow.candidates}_seed{cfg.seed}"
        if marker.exists():
            return False
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
        return True

    def __call__(self, cfg, *, out_dir, show_progress: bool = True):
        if cfg.seed in self.raise_seeds:
            raise RuntimeError(f"planned failure at seed {cfg.seed}")
        time.sleep(self.sleep)
        final = Path(out_dir)
        tmp = final.parent / f".{final.name}.partial-{os.getpid()}"
        (tmp / "images").mkdir(parents=True)
        (tmp / "plots").mkdir()
        rng = np.random.default_rng(cfg.seed * 100 + cfg.flow.candidates)
        (tmp / "images" / "candidate_0.png").write_bytes(rng.bytes(300))
        if self._dies(cfg):
            if self.die == "exit":
                os._exit(17)
            if self.die == "abort":
                raise Abort(f"abort at seed {cfg.seed}")
            raise SystemExit(5)
        (tmp / "video.mp4").write_bytes(rng.bytes(5000))
        success = expected_success(cfg)
        results = {"task": cfg.task, "robot": cfg.robot, "seed": cfg.seed, "success": success,
                   "failure_class": expected_failure(cfg), "message": "cheap", "metrics": {},
                   "seconds": {"setup": 1.0 + cfg.seed, "execute": 2.0, "total": 3.0 + cfg.seed},
                   "config": json.loads(cfg.model_dump_json())}
        (tmp / "results.json").write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
        if final.exists():  # a rerun replaces the folder, as run_task does
            shutil.rmtree(final)
        os.rename(tmp, final)
        return results, final
