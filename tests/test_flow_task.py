"""The embedded video source in a real task scene: PlaceCup at 320x240, few frames."""

import numpy as np
import pytest

pytestmark = [pytest.mark.render, pytest.mark.slow]


def test_imagined_video_in_task_scene_gives_accurate_flow_and_restores_the_scene(tmp_path):
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401  (registers the envs)
    from physflow.flow.generator import FlowGenerator
    from physflow.flow.task_video import ImaginedTaskVideoSource, task_request
    from flow_truth import true_surface_motion
    from physflow.flow.video import VideoCandidate

    env = gym.make("PhysflowPlaceCup-v1", robot_uids="panda", obs_mode="rgb+depth+segmentation",
                   sensor_configs=dict(width=320, height=240))
    try:
        env.reset(seed=3)
        u = env.unwrapped
        before = u.object_pose_np()
        source = ImaginedTaskVideoSource(env, frame_count=15, count=1, implausible=("wrong_way",), seed=3)
        result = FlowGenerator(source, image_dir=tmp_path).generate(task_request(env))
        after = u.object_pose_np()
        np.testing.assert_allclose(after.position, before.position, atol=1e-6)  # scene restored
        assert result.candidates[result.selected].label == "natural-0"
        assert not result.candidates[1].score.plausible
        flow = result.flow
        assert flow.object_name == "cup" and flow.frame_count == 15 and flow.point_count >= 30
        # The flow ends where the task's goal puts the cup.
        goal = u.task_spec().goal
        shift = np.nanmedian(flow.points[-1][flow.visible[-1]] - flow.points[0][flow.visible[-1]], axis=0)
        np.testing.assert_allclose(shift, goal.goal.position - goal.start.position, atol=0.01)
        # Accuracy against the rendered motion (re-rendered: the generator keeps no videos).
        motion = source.motions()[0]
        video = source.render(motion)
        res = FlowGenerator(source).extract(VideoCandidate("natural-0", video, True), task_request(env))
        mask0 = video.object_mask("cup")[0]
        truth = true_surface_motion(video, res.tracks.pixels[0, res.grounding.kept_index], mask0)
        err = np.linalg.norm(res.flow.points - truth, axis=2)[res.flow.visible]
        assert np.median(err) < 0.006
    finally:
        env.close()
