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
    assert results["privileged"] == []  # on the volumetric plant every switch left out is perceived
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


@pytest.mark.slow
def test_run_identifies_the_twin_on_probes_and_records_it(tmp_path, monkeypatch):
    """``deformable.twin: identified``: two probes, stage 1 (cut to two generations of two here),
    the fit adopted where it predicts the held-out probe's clouds no worse, and recorded with both
    twins' held-out prediction error."""
    import physflow.run.rope_identify as ri

    fit = ri.identify_twin
    monkeypatch.setattr(ri, "identify_twin", lambda *a, **k: fit(*a, **{**k, "generations": 2, "population": 2}))
    results, _ = _run(tmp_path, TWIN_ROPE.replace("plant: volumetric}", "plant: volumetric, twin: identified}"))
    twin = results["twin"]
    print({k: twin[k] for k in twin if k.startswith("heldout")}, twin["identified"])
    assert "rope_particles" not in results["privileged"]
    assert set(twin["identified"]["values"]) == set(ri.IDENTIFIED) == set(twin["default"])
    assert twin["identified"]["generations"] == 2
    assert twin["identified"]["chamfer_end_mm"] <= twin["identified"]["chamfer_start_mm"]
    for name in ("default", "identified"):
        errors = twin[f"heldout_error_mm_{name}"]
        assert set(errors) == {"1s", "3s"} and all(0 < mean <= peak < 100 for mean, peak in errors.values())
        assert 0 < twin[f"heldout_chamfer_mm_{name}"] < 50
    # the held-out clouds decide which twin is adopted
    better = twin["heldout_chamfer_mm_identified"] <= twin["heldout_chamfer_mm_default"]
    assert twin["adopted"] == ("identified" if better else "default")
    assert twin["adopted_values"] == (twin["identified"]["values"] if better else twin["default"])
    assert results["config"]["deformable"]["twin"] == "identified"
