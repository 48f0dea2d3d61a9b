"""With every oracle switch off that has a perceived replacement, a run reads no simulator state
after its observation: the env's state accessors raise from then on (the task spec's goal,
boxes, table height and labels; object poses; the rest check), and the run still goes through
flow generation, selection and execution. ``results.json`` ``privileged`` then lists only the
imagined video's rendering without the robot (a rendering choice, no read: see the oracle)."""

import json

import pytest

from physflow.cli import main

pytestmark = pytest.mark.slow

PERCEIVED_CUP = """
task: PhysflowPlaceCup-v1
robot: panda
seed: 0
camera: {width: 240, height: 180}
flow: {candidates: 2, implausible: [wrong_way], frame_count: 21, fps: 8.0, track_grid: 16, calibration: affine}
execution: {video: false}
oracle: {grounding: false, robot_hidden: false, video_robot_hidden: false, sensor_depth: false, video_depth: false,
         video_goal: false, selector_goal: false, obstacles: false, table_height: false, object_at_rest: false}
"""

HIDDEN_SPEC_FIELDS = ("goal", "obstacles", "table_height", "segmentation_ids")
HIDDEN_ENV_READS = ("object_pose_np", "actor_pose", "object_at_rest", "link_seg_ids", "rope_positions")


class GuardedSpec:
    """A task spec whose simulator truths raise when read; its public fields pass."""

    def __init__(self, spec):
        self._spec = spec

    def __getattr__(self, name):
        if name in HIDDEN_SPEC_FIELDS:
            raise AssertionError(f"task_spec().{name} read after the observation")
        return getattr(self._spec, name)


def _refuse(name):
    def refuse(*args, **kwargs):
        raise AssertionError(f"env.{name}() called after the observation")
    return refuse


# Spot opening the drawer
PERCEIVED_DRAWER = PERCEIVED_CUP.replace("task: PhysflowPlaceCup-v1\nrobot: panda",
                                        "task: PhysflowOpenDrawer-v1\nrobot: spot_arm")


def _guarded_run(tmp_path, monkeypatch, config: str) -> dict:
    """results.json of a run of ``config`` whose env refuses every simulator read after the
    Perception is built (what the observation and the embedded renderer's anchor need)."""
    from physflow.run import perception as perception_module

    original = perception_module.Perception.__init__
    guarded = []

    def init_then_guard(self, env, cfg, truths=None):
        original(self, env, cfg, truths)
        snapshot = GuardedSpec(self.u.task_spec())  # its public fields stay readable
        monkeypatch.setattr(self.u, "task_spec", lambda: snapshot, raising=False)
        for name in HIDDEN_ENV_READS:
            if hasattr(self.u, name):
                monkeypatch.setattr(self.u, name, _refuse(name))
        guarded.append(self.u)

    monkeypatch.setattr(perception_module.Perception, "__init__", init_then_guard)
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(config)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 0
    assert guarded
    return json.loads((out / "results.json").read_text())


def test_perceived_run_reads_no_simulator_state_after_observe(tmp_path, monkeypatch):
    results = _guarded_run(tmp_path, monkeypatch, PERCEIVED_CUP)
    assert results["privileged"] == []
    assert [c["label"] for c in results["candidates"]] == ["natural-0", "natural-1", "wrong_way"]
    assert results["execution"], results["message"]  # the executor ran on the perceived observation
    assert results["failure_class"] != "video"  # the wrong-way candidate was not chosen


def test_perceived_drawer_run_reads_no_simulator_state_after_observe(tmp_path, monkeypatch):
    """The drawer found as its cabinet's front, the video's opening and the selector's target
    out of that front, the cabinet an observed obstacle: nothing read after the observation."""
    results = _guarded_run(tmp_path, monkeypatch, PERCEIVED_DRAWER)
    assert results["privileged"] == []
    assert results["conditioning"]["goal"].startswith("the stated opening")
    assert [c["label"] for c in results["candidates"]] == ["natural-0", "natural-1", "wrong_way"]
    assert results["execution"], results["message"]
    assert results["failure_class"] != "video"
