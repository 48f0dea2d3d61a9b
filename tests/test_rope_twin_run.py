"""`physflow run` of the rope task on the hidden volumetric plant with the perceived rope state
(``oracle.rope_particles: false``) at the smallest budgets: the run completes, reads no true
particles, and records the plant's drawn values for evaluation."""

import numpy as np
import pytest

from physflow.tasks.volumetric_rope import draw_hidden_values
from test_runner_end_to_end import TINY_ROPE, _run, _straightness

TWIN_ROPE = TINY_ROPE.replace("extra_steps: 0}", "extra_steps: 0, plant: volumetric}") + \
    "oracle: {rope_particles: false}\n"


@pytest.mark.slow
def test_run_rope_task_on_the_hidden_plant_from_depth_sensors(tmp_path):
    assert "plant: volumetric" in TWIN_ROPE
    results, out = _run(tmp_path, TWIN_ROPE)
    print({k: results[k] for k in ("success", "failure_class", "metrics", "privileged")}, results["seconds"])
    assert "rope_particles" not in results["privileged"]
    assert "table_height" in results["privileged"]  # the estimator's floor is still the task's table
    assert "depth sensors" in results["conditioning"]["goal"]
    plant = results["plant"]
    assert plant["kind"] == "volumetric" and plant["seed"] == 1 and plant["particle_count"] > 300
    assert plant["spring_Y"] == draw_hidden_values(1)["spring_Y"]
    assert results["execution"]["mpc_steps"] >= 1
    # the metrics are the task's criterion on the plant's centreline, which the run recorded
    from physflow.sim.recording import SpringMassTrajectory

    q = SpringMassTrajectory.load(out / "sim.npz").particle_q.astype(np.float64)
    length, deviation = _straightness(q[-1])
    assert np.isclose(results["metrics"]["end_to_end"], length, atol=2e-3)
    assert np.isclose(results["metrics"]["max_deviation"], deviation, atol=2e-3)
