"""What a user reads of a run at a glance: each flow candidate's verdict (on its image, in
results.json, in the viewer and the summary table), the video's own label kept apart from the
selector's checks, the robot listed once, and a robot URDF that is found on another machine."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from bad_input_files import flow
from physflow.flow.generator import CandidateResult, FlowGenerator, FlowRequest
from physflow.flow.images import candidate_caption, draw_flow_image
from physflow.flow.types import ObjectFlow
from physflow.viz.robot_trajectory import RobotTrajectory, package_urdf_path, resolve_package_path
from physflow.viz.run_files import RunFormatError, RunRecord, candidate_captions, flow_layer_labels, load_run, write_run


def test_caption_says_the_verdict_and_why():
    assert candidate_caption(1, "natural-1", cost=0.41, selected=True) == ["#1 natural-1: SELECTED, cost 0.41"]
    assert candidate_caption(0, "natural-0", cost=0.52, selected=False, selected_index=1, selected_cost=0.41) == [
        "#0 natural-0: not selected, cost 0.52 > #1's 0.41"]
    assert candidate_caption(2, "jump", cost=9.0, failed_checks=["acceleration 31 > 15"], selected=False) == [
        "#2 jump: rejected, cost 9", "failed: acceleration 31 > 15"]
    assert candidate_caption(0, "natural-0", cost=1.5, failed_checks=["target 0.07 > 0.05"], selected=True) == [
        "#0 natural-0: SELECTED (least implausible), cost 1.5", "failed: target 0.07 > 0.05"]
    assert candidate_caption(3, "wrong_way", cost=None, selected=False, error="no track survived") == [
        "#3 wrong_way: no flow", "no track survived"]


def _moving(offsets: np.ndarray) -> ObjectFlow:
    """A 12-point flow whose x follows ``offsets`` (T,) [m]."""
    base = flow()
    pts = base.points[:1].astype(np.float64) + np.asarray(offsets)[:, None, None] * [1.0, 0.0, 0.0]
    return ObjectFlow(pts, np.ones(pts.shape[:2], bool), 8.0, "cup", "rigid")


class _Prepared:
    """A video source of labelled placeholders; ``extract`` is patched to return their flows."""

    def __init__(self, labels):
        self.labels = labels

    def candidates(self):
        for label in self.labels:
            yield SimpleNamespace(label=label)


def test_generator_images_carry_the_selectors_verdict(tmp_path, monkeypatch):
    t = np.arange(8) / 8.0
    flows = {"smooth": _moving(0.1 * t), "curved": _moving(0.1 * t + 0.02 * t**2),
             "jump": _moving(np.where(t < 0.5, 0.0, 0.5))}  # teleports 50 cm in one frame: 32 m/s^2
    frame = np.zeros((120, 160, 3), np.uint8)

    def extract(self, candidate, request):
        return CandidateResult(candidate.label, candidate.label != "jump", flow=flows[candidate.label], first_frame=frame,
                               intrinsics=np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]]),
                               world_to_camera=np.eye(4))

    captions = {}
    import physflow.flow.generator as generator

    def draw(first_frame, flow_, intrinsics, world_to_camera, *, label=None):
        captions[len(captions)] = label
        return draw_flow_image(first_frame, flow_, intrinsics, world_to_camera, label=label)

    monkeypatch.setattr(FlowGenerator, "extract", extract)
    monkeypatch.setattr(generator, "draw_flow_image", draw)
    gen = FlowGenerator(_Prepared(["curved", "smooth", "jump"]), image_dir=tmp_path)
    request = FlowRequest("cup", "rigid", "move the cup", reference_depth=np.ones((120, 160)), table_height=0.0)
    result = gen.generate(request)
    assert result.selected == 1  # the smooth one: the lowest cost
    assert captions[0][0].startswith("#0 curved: not selected, cost ") and captions[0][0].endswith(
        f"> #1's {result.candidates[1].score.cost:.3g}")
    assert captions[1] == [f"#1 smooth: SELECTED, cost {result.candidates[1].score.cost:.3g}"]
    assert captions[2][0].startswith("#2 jump: rejected") and captions[2][1].startswith("failed: acceleration")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["candidate_0.png", "candidate_1.png", "candidate_2.png"]

    from physflow.run.runner import candidate_records

    records = candidate_records(result)
    assert [(r["label"], r["video_label_plausible"], r["selected"], r["selector_plausible"]) for r in records] == [
        ("curved", True, False, True), ("smooth", True, True, True), ("jump", False, False, False)]
    assert records[2]["selector_checks"][0].startswith("acceleration") and records[1]["selector_checks"] == []
    assert [r["flow_index"] for r in records] == [0, 1, 2] and "plausible" not in records[0]


def test_a_two_line_caption_draws_a_taller_box():
    frame = np.zeros((240, 320, 3), np.uint8)
    K, E = np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]]), np.eye(4)
    one = draw_flow_image(frame, flow(), K, E, label=["#0 a: SELECTED, cost 0.1"])
    two = draw_flow_image(frame, flow(), K, E, label=["#0 a: rejected, cost 3", "failed: target 0.2 > 0.05"])
    rows = lambda img: np.nonzero((img[:, :20] == 255).all(axis=2).any(axis=1))[0]  # noqa: E731  white box rows
    assert rows(one).max() < rows(two).max() and rows(one).min() == rows(two).min() == 4


RESULTS = {"task": "PhysflowPlaceCup-v1", "robot": "panda", "seed": 0, "success": True, "candidates": [
    {"index": 0, "label": "natural-0", "video_label_plausible": True, "selected": False, "selector_plausible": True,
     "selector_checks": [], "score": 0.52, "error": None, "flow_index": None},
    {"index": 1, "label": "natural-1", "video_label_plausible": True, "selected": True, "selector_plausible": True,
     "selector_checks": [], "score": 0.41, "error": None, "flow_index": 0},
    {"index": 2, "label": "wrong_way", "video_label_plausible": False, "selected": False, "selector_plausible": False,
     "selector_checks": ["target 0.2 > 0.05"], "score": 7.0, "error": None, "flow_index": 1}]}


def _robot(urdf="panda.urdf"):
    return RobotTrajectory("panda", urdf, ("j1",), np.zeros((3, 1)), 10.0)


def test_viewer_lists_the_robot_once_and_every_verdict(tmp_path):
    from physflow.viz.viewer import summary_markdown

    record = RunRecord(source=tmp_path, title="PlaceCup", flows=(flow(), flow()), selected_flow=0, robot=_robot(),
                       results=RESULTS)
    text = summary_markdown(record)
    assert [line for line in text.splitlines() if line.startswith("- robot")] == [
        "- robot: panda, 3 frames, 0 EE waypoints"]
    assert "  - #1 natural-1: SELECTED, cost 0.41" in text
    assert "  - #0 natural-0: not selected, cost 0.52 > #1's 0.41" in text
    assert "  - #2 wrong_way: rejected, cost 7 / failed: target 0.2 > 0.05 / video generated as implausible" in text
    assert flow_layer_labels(record) == ["Flow 0: #1 natural-1 (selected)", "Flow 1: #2 wrong_way"]
    bare = RunRecord(source=tmp_path, title="x", flows=(flow(),), selected_flow=0, results={"robot": "panda"})
    assert "- robot: panda" in summary_markdown(bare) and flow_layer_labels(bare) == ["Flow 0 (selected)"]


def test_run_folder_candidates_round_trip_and_bad_ones_are_named(tmp_path):
    write_run(tmp_path / "run", results=RESULTS, flows=[flow(), flow()], selected_flow=0)
    record = load_run(tmp_path / "run")
    assert candidate_captions(record.results)[1] == ["#1 natural-1: SELECTED, cost 0.41"]
    path = tmp_path / "run" / "results.json"
    path.write_text(json.dumps(dict(json.loads(path.read_text()), candidates={"a": 1})))
    with pytest.raises(RunFormatError, match=r"results\.json: candidates must be a list of objects"):
        load_run(tmp_path / "run")


def test_candidates_of_an_older_run_show_label_and_cost_only():
    old = {"candidates": [{"label": "natural-0", "plausible": True, "score": 0.4, "checks": "passed", "error": None}]}
    assert candidate_captions(old) == [["#0 natural-0: cost 0.4"]]


def test_summary_table_shows_each_candidate():
    from physflow.run.outputs import summary_table

    table = summary_table(dict(RESULTS, metrics={}, seconds={}, failure_class=None))
    rows = {line.split("  ")[0]: line.split("  ")[-1].strip() for line in table.splitlines()}
    assert rows["flow candidate 2"] == "#2 wrong_way: rejected, cost 7 / failed: target 0.2 > 0.05 / video generated as implausible"


def _package(root, name="robotpkg"):
    (root / name / "assets").mkdir(parents=True)
    (root / name / "__init__.py").write_text("")
    urdf = root / name / "assets" / "arm.urdf"
    urdf.write_text("<robot name='arm'/>")
    return urdf


def test_robot_urdf_is_stored_package_relative_and_found_on_another_machine(tmp_path, monkeypatch):
    here = _package(tmp_path / "machine_a")
    monkeypatch.syspath_prepend(str(tmp_path / "machine_a"))
    ref = package_urdf_path(here, ["not_installed_pkg", "robotpkg"])
    assert ref == "package://robotpkg/assets/arm.urdf"
    saved = _robot(ref).save(tmp_path / "run" / "robot.npz")
    # the run folder moves to machine B, where the package is installed elsewhere
    import sys

    monkeypatch.setattr(sys, "path", [p for p in sys.path if "machine_a" not in p])
    sys.modules.pop("robotpkg", None)
    there = _package(tmp_path / "machine_b")
    monkeypatch.syspath_prepend(str(tmp_path / "machine_b"))
    assert RobotTrajectory.load(saved).resolved_urdf(saved.parent) == there.resolve()
    assert package_urdf_path(tmp_path / "elsewhere.urdf", ["robotpkg"]) == str(tmp_path / "elsewhere.urdf")
    with pytest.raises(ValueError, match=r"package://nowhere_pkg/a\.urdf: the Python package 'nowhere_pkg' is not installed"):
        resolve_package_path("package://nowhere_pkg/a.urdf")


def test_the_robots_urdfs_are_named_by_package():
    from physflow.robots import robot_description
    from physflow.run.runner import ROBOT_PACKAGES

    refs = {uid: package_urdf_path(robot_description(uid).urdf_path, ROBOT_PACKAGES) for uid in ("panda", "spot_arm")}
    assert refs == {"panda": "package://mani_skill/assets/robots/panda/panda_v2.urdf",
                    "spot_arm": "package://physflow.robots/assets/spot_arm.urdf"}
    assert all(resolve_package_path(r).is_file() for r in refs.values())


def test_plots_and_video_are_written_atomically(tmp_path):
    import cv2

    from physflow.run.outputs import plot_series, write_video

    png = plot_series(tmp_path / "cost.png", {"a": (np.arange(3), np.arange(3.0))}, title="t", xlabel="x", ylabel="y")
    assert cv2.imread(str(png)).shape[2] == 3
    with pytest.raises(ValueError, match=r"write_video: frame 1 is uint8 \(32, 32, 3\); every frame must be uint8"):
        write_video(tmp_path / "video.mp4", [np.zeros((64, 64, 3), np.uint8), np.zeros((32, 32, 3), np.uint8)], 10.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cost.png"]  # no half video, no temporary file
