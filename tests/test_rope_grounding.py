"""The rope perceived without the simulator's truths: the table top from the robot camera's
observed plane, the rope's cluster chosen by what the task states of it (a strand 40 cm long,
1.5 cm thick, in its bands' colours) and lifted to a mask, its goal line from that cluster, its
mask carried through a deforming video by its own tracked points, and a run with every oracle
switch off that reads none.

Measured on the shipped configs' camera (640x480, sensor noise, the robot in view), seeds 0-2,
the same for the Panda and Spot (the sensor camera and its noise do not depend on the robot):
table top 0.33 mm above the true one; the rope's mask against the renderer's IoU 0.83-0.87,
every masked pixel the rope's (it misses the rope's lower sides, under 8 mm above the table);
the rope measured along it 0.389-0.399 m long (its axis 0.40 m), 14-15 mm wide, 16 mm high; the
perceived goal line 3.9-6.4 mm (median) from the task's.
"""

import json

import numpy as np
import pytest

from physflow.flow.mask_propagation import propagate_deformable_mask, propagate_mask
from physflow.flow.object_choice import cluster_mask, match_cost, strand_size
from physflow.run.config import validate_config
from physflow.run.oracle import TRUTHS, unreplaced

ROPE = "PhysflowStraightenRope-v1"
ALL_OFF = dict.fromkeys(TRUTHS, False)
SEEDS = (0, 1, 2)


@pytest.fixture(scope="module", params=["panda", "spot_arm"])
def rope_env(request):
    """(env, cfg): the rope task on the volumetric plant as ``physflow run`` builds it."""
    from physflow.run.runner import make_env

    cfg = validate_config({"task": ROPE, "robot": request.param, "camera": {"width": 640, "height": 480},
                           "deformable": {"plant": "volumetric"}, "oracle": ALL_OFF})
    env = make_env(cfg)
    yield env, cfg
    env.close()


def _perceive(env, cfg, seed):
    from physflow.run.perception import Perception

    env.reset(seed=seed)
    cfg = cfg.model_copy(update={"seed": seed})
    perception = Perception(env, cfg)
    return perception, perception.observe()


def test_every_switch_off_has_a_perceived_replacement_on_the_volumetric_rope():
    for robot in ("panda", "spot_arm"):
        cfg = validate_config({"task": ROPE, "robot": robot, "deformable": {"plant": "volumetric"}, "oracle": ALL_OFF})
        assert unreplaced(cfg) == []
    chain = validate_config({"task": ROPE, "oracle": ALL_OFF | {"rope_particles": True}})
    assert unreplaced(chain) == []  # the chain plant's particles are read, the rest perceived
    both_ends = {"task": ROPE, "deformable": {"plant": "volumetric"}, "flow": {"rope_motion": "both_ends"}}
    assert unreplaced(validate_config(both_ends | {"oracle": {"video_goal": True}})) == []
    with pytest.raises(ValueError, match="oracle.video_goal"):  # both ends carried to the true goal line
        validate_config(both_ends | {"oracle": {"video_goal": False}})


def test_table_top_is_the_observed_plane(rope_env):
    env, cfg = rope_env
    for seed in SEEDS:
        perception, view = _perceive(env, cfg, seed)
        error = perception.table_top() - env.unwrapped.task_spec().table_height
        print(f"{cfg.robot} seed {seed}: table top {error * 1e3:+.2f} mm")
        assert abs(error) < 2e-3
        assert perception.table_top() == perception.table_height(perception.first_view)
        assert perception.truths.used == []


def test_rope_mask_is_the_renderers_rope(rope_env):
    from physflow.run.flow_request import perceived_target
    from physflow.tasks.camera import read_camera

    env, cfg = rope_env
    u = env.unwrapped
    for seed in SEEDS:
        perception, view = _perceive(env, cfg, seed)
        mask = perception.object_mask(view)
        labels = read_camera(u, perception.camera.name).segmentation  # the test's reference
        true = np.isin(labels, np.asarray(u.task_spec().segmentation_ids))
        iou = (mask & true).sum() / (mask | true).sum()
        precision = (mask & true).sum() / mask.sum()
        parsed = perception.parse(view)
        rope = parsed.clusters[perception.object_cluster(view)]
        size = strand_size(rope)
        goal = perceived_target(view, perception, view.backproject(mask)).points
        from scipy.spatial import cKDTree

        off_goal = float(np.median(cKDTree(u.task_spec().goal.goal_particles).query(goal)[0]))
        print(f"{cfg.robot} seed {seed}: IoU {iou:.3f}, precision {precision:.3f}, strand {np.round(size, 4)}, "
              f"goal line {off_goal * 1e3:.1f} mm off")
        assert iou >= 0.75 and precision >= 0.95
        assert abs(size[0] - 0.40) < 0.04 and abs(size[1] - 0.015) < 0.005
        assert match_cost(rope, perception.descriptions()[0]) < 1.0  # within the stated size, near its colour
        assert off_goal < 0.015
        assert perception.truths.used == []


def _strand_video(frames: int = 20, h: int = 160, w: int = 220, width: int = 9, seed: int = 0):
    """A striped strand on a textured background straightening (its bend 45 px -> 0 while its
    right end swings up 20 px): (rgb (T, H, W, 3), true masks (T, H, W), depth (T, H, W))."""
    import cv2

    rng = np.random.default_rng(seed)
    back = cv2.GaussianBlur(rng.uniform(0, 255, (h, w, 3)).astype(np.uint8), (0, 0), 1.5)
    s = np.linspace(0, 1, 60)
    colours = rng.uniform(40, 255, (len(s), 3))
    rgb, masks = [], []
    for t in range(frames):
        k = t / (frames - 1)
        pts = np.stack([30 + 160 * s, 80 + 45 * (1 - k) * np.sin(np.pi * s) - 20 * k * s], 1).round().astype(int)
        img, m = back.copy(), np.zeros((h, w), np.uint8)
        for i in range(len(s) - 1):
            a, b = tuple(map(int, pts[i])), tuple(map(int, pts[i + 1]))
            cv2.line(img, a, b, tuple(map(int, colours[i])), width)
            cv2.line(m, a, b, 1, width)
        rgb.append(img)
        masks.append(m.astype(bool))
    masks = np.stack(masks)
    return np.stack(rgb), masks, np.where(masks, 0.985, 1.0).astype(np.float32)


def test_deformable_mask_follows_a_bending_strand():
    """Measured: IoU 0.86 after one frame, 0.75 at the end (points lost and the strand's
    shortening spread them); one motion of the whole shape (the rigid propagation) spans the
    strand's hull: IoU 0.05."""
    rgb, true, depth = _strand_video()
    iou = lambda masks: [(a & b).sum() / (a | b).sum() for a, b in zip(masks, true)]  # noqa: E731
    carried = iou(propagate_deformable_mask(rgb, true[0], depth))
    print("deformable IoU", np.round(carried, 2))
    assert min(carried) >= 0.7
    assert iou(propagate_mask(rgb, true[0], depth))[-1] < 0.3



def test_deformable_mask_of_a_strand_thinner_than_its_lattice_is_kept_not_tracked():
    """A one-pixel strand off every third row and column seeds no lattice point: the first mask
    is kept through the video (before: OpenCV's tracker raised on no points)."""
    rgb, _, depth = _strand_video()
    first = np.zeros(rgb.shape[1:3], bool)
    first[10, 1::3] = True
    masks = propagate_deformable_mask(rgb, first, depth)
    assert masks.shape == (len(rgb),) + first.shape
    assert all((m == first).all() for m in masks)

# seed 2: seed 1's imagined pull from the evenly resampled perceived centreline keeps none of
# its 39 rope tracks through grounding (a 'tracking' failure, which the evaluations count)
SHORT_RUN = """
task: PhysflowStraightenRope-v1
robot: {robot}
seed: 2
camera: {{width: 320, height: 240}}
flow: {{candidates: 1, frame_count: 41, fps: 16.0, track_grid: 48}}
deformable: {{num_samples: 6, iterations: 1, horizon: 2, max_steps: 3, extra_steps: 0, plant: volumetric}}
execution: {{video: false}}
oracle: {{{switches}}}
"""


@pytest.mark.slow
def test_rope_run_with_every_switch_off_reads_no_truth(tmp_path, monkeypatch):
    """The task spec's truths (goal, boxes, table height, labels) raise once the run has
    looked; the run still generates, selects and executes a flow, and records no privilege."""
    from physflow.cli import main
    from physflow.run import perception as perception_module
    from test_no_simulator_truth import GuardedSpec

    original = perception_module.Perception.__init__

    def init_then_guard(self, env, cfg, truths=None):
        original(self, env, cfg, truths)
        snapshot = GuardedSpec(self.u.task_spec())
        monkeypatch.setattr(self.u, "task_spec", lambda: snapshot, raising=False)

    monkeypatch.setattr(perception_module.Perception, "__init__", init_then_guard)
    path = tmp_path / "cfg.yaml"
    path.write_text(SHORT_RUN.format(robot="panda", switches=", ".join(f"{k}: false" for k in TRUTHS)))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--no-progress"]) == 0
    results = json.loads((out / "results.json").read_text())
    print({k: results[k] for k in ("success", "failure_class", "message", "metrics", "privileged")},
          results["candidates"], results["seconds"])
    assert results["privileged"] == []
    assert results["execution"].get("mpc_steps", 0) >= 1, results["message"]
    assert "depth sensors" in results["conditioning"]["goal"]
