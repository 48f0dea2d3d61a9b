"""The viser app without a browser: layers follow the timeline, playback advances and stops."""

from __future__ import annotations

import time

import numpy as np
import pytest

from physflow.flow.types import ObjectFlow
from physflow.sim.recording import SpringMassTrajectory
from physflow.viz.run_files import RunRecord


def _record(tmp_path) -> RunRecord:
    frames, n = 11, 6
    t = np.arange(frames)[:, None, None]
    q = np.zeros((frames, n, 3), np.float32) + np.array([0.1, 0.0, 0.0], np.float32) * t  # 0.1 m per frame along x
    q[:, :, 1] = np.arange(n) * 0.02
    sim = SpringMassTrajectory(q, [[i, i + 1] for i in range(n - 1)], fps=10.0)
    visible = np.ones((frames, 3), bool)
    visible[4] = False  # no keypoint tracked in frame 4
    flow = ObjectFlow(q[:, :3] + 0.01, visible, 10.0, "rope", "deformable")
    return RunRecord(source=tmp_path, title="unit", flows=(flow,), selected_flow=0, sim=sim)


@pytest.fixture
def viewer(tmp_path):
    from physflow.viz.viewer import RunViewer

    app = RunViewer(_record(tmp_path), port=0)
    yield app
    app.stop()


def test_layers_follow_the_timeline(viewer):
    sim_layer, flow_layer = viewer.layers["Spring-mass"], viewer.layers["Flow 0 (selected)"]
    assert viewer.time_slider.max == pytest.approx(1.0) and viewer.time_slider.step == pytest.approx(0.1)
    viewer.time_slider.value = 0.26  # nearest frame: 3
    np.testing.assert_allclose(sim_layer.particles.points, viewer.record.sim.particle_q[3], atol=1e-6)
    np.testing.assert_allclose(sim_layer.springs.points, viewer.record.sim.spring_segments(3), atol=1e-6)
    np.testing.assert_allclose(flow_layer.now.points, viewer.record.flows[0].points[3], atol=1e-6)
    assert flow_layer.now.visible
    viewer.time_slider.value = 0.4  # frame 4: nothing tracked, the keypoint marker hides
    assert not flow_layer.now.visible
    viewer.layer_checkboxes["Spring-mass"].value = False
    assert not sim_layer.root.visible and flow_layer.root.visible


def test_playback_advances_and_stops_at_the_end(viewer):
    viewer.loop_checkbox.value = False
    viewer.speed_slider.value = 2.0
    viewer.play()
    assert viewer.play_button.label == "Pause"
    time.sleep(0.25)
    assert 0.0 < viewer.time_slider.value < 1.0
    deadline = time.monotonic() + 5.0
    while viewer.playing and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not viewer.playing and viewer.play_button.label == "Play"
    assert viewer.time_slider.value == pytest.approx(1.0)
    np.testing.assert_allclose(viewer.layers["Spring-mass"].particles.points, viewer.record.sim.particle_q[-1],
                               atol=1e-6)
    viewer.play()  # from the end it restarts at 0
    time.sleep(0.2)
    viewer.pause()
    t = viewer.time_slider.value
    assert 0.0 < t < 1.0
    time.sleep(0.2)
    assert viewer.time_slider.value == t  # paused: time stands still


def test_single_saved_state_is_static(tmp_path):
    from physflow.viz.viewer import RunViewer

    q = np.array([[[0.0, 0.0, 0.1], [0.05, 0.0, 0.1]]], np.float32)  # one frame: a saved state
    record = RunRecord(source=tmp_path, title="state", sim=SpringMassTrajectory(q, [[0, 1]], fps=30.0))
    app = RunViewer(record, port=0)
    try:
        assert record.duration == 0.0 and app.time_slider.max == 0.0 and app.play_button.disabled
        app.play()
        assert not app.playing
        np.testing.assert_allclose(app.layers["Spring-mass"].particles.points, q[0], atol=1e-6)
    finally:
        app.stop()
