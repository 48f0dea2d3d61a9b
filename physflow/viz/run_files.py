"""The run folder: what one ``physflow run`` leaves on disk, and what ``physflow view`` reads.

Layout (version 1)::

    RUN_DIR/
      results.json              JSON object; written LAST, so its presence marks a complete run.
                                Keys read here: "layout_version" (1), "selected_flow" (int index
                                into flows/ or null), "task" (str, shown as the title). Any other
                                keys (timings, success, ...) are the runner's and are shown as-is;
                                "candidates" (list of objects: index, label,
                                video_label_plausible, selected, selector_plausible,
                                selector_checks, score, error, flow_index into flows/) is
                                shown as one verdict per flow candidate.
      scene.npz                 initial point cloud: points (P, 3) float32 [m], colors (P, 3) uint8
      flows/candidate_00.npz    ObjectFlow files (physflow.flow.types), indices 0..N-1, no gaps
      sim.npz                   SpringMassTrajectory (physflow.sim.recording)
      robot.npz                 RobotTrajectory (physflow.viz.robot_trajectory)

Every file except results.json is optional. All positions are in the world frame (the ManiSkill
scene frame), metres, z up. ``write_run`` validates everything before writing anything.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physflow.files import write_bytes_atomic, write_npz_atomic
from physflow.flow.images import candidate_caption
from physflow.flow.types import FlowFormatError, ObjectFlow

from .robot_trajectory import RobotTrajectory, RobotTrajectoryFormatError

__all__ = [
    "RUN_LAYOUT_VERSION", "RESULTS_FILE", "SCENE_FILE", "FLOWS_DIR", "SIM_FILE", "ROBOT_FILE",
    "RunFormatError", "ScenePointCloud", "RunRecord", "candidate_file_name", "write_run", "load_run",
    "load_view_input", "candidate_captions", "flow_layer_labels",
]

RUN_LAYOUT_VERSION = 1
RESULTS_FILE = "results.json"
SCENE_FILE = "scene.npz"
FLOWS_DIR = "flows"
SIM_FILE = "sim.npz"
ROBOT_FILE = "robot.npz"
SCENE_FORMAT_VERSION = 1
_CANDIDATE_RE = re.compile(r"^candidate_(\d+)\.npz$")


class RunFormatError(ValueError):
    """A run folder or one of its files is missing, unreadable or malformed (the message names it)."""


def candidate_file_name(index: int) -> str:
    """File name of flow candidate ``index`` inside ``flows/``."""
    return f"candidate_{int(index):02d}.npz"


@dataclass(frozen=True)
class ScenePointCloud:
    """The scene's initial coloured point cloud.

    Attributes:
        points: (P, 3) float32 [m], world frame.
        colors: (P, 3) uint8 RGB.
    """

    points: np.ndarray
    colors: np.ndarray

    def __post_init__(self) -> None:
        pts, cols = np.asarray(self.points), np.asarray(self.colors)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 1 or not np.issubdtype(pts.dtype, np.floating):
            raise RunFormatError(f"scene points: expected a float (P>=1, 3) array, got {pts.dtype} {pts.shape}")
        if not np.isfinite(pts).all():
            raise RunFormatError(f"scene points: {int((~np.isfinite(pts).all(1)).sum())} rows are not finite")
        if cols.shape != pts.shape or cols.dtype != np.uint8:
            raise RunFormatError(f"scene colors: expected uint8 {pts.shape} to match points, "
                                 f"got {cols.dtype} {cols.shape}")
        for name, arr in (("points", pts.astype(np.float32, copy=True)), ("colors", cols.copy())):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def save(self, path: str | os.PathLike) -> Path:
        """Write to ``path`` (.npz) atomically."""
        return write_npz_atomic(path, {"format_version": np.int64(SCENE_FORMAT_VERSION),
                                       "points": self.points, "colors": self.colors})

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ScenePointCloud":
        """Read a file written by :meth:`save`."""
        with _open_npz(path) as data:
            _require_keys(path, data, ("format_version", "points", "colors"))
            if int(data["format_version"]) != SCENE_FORMAT_VERSION:
                raise RunFormatError(f"{path}: format_version {int(data['format_version'])}, "
                                     f"this physflow reads {SCENE_FORMAT_VERSION}")
            try:
                return cls(data["points"], data["colors"])
            except RunFormatError as err:
                raise RunFormatError(f"{path}: {err}") from None


@dataclass(frozen=True)
class RunRecord:
    """Everything the viewer can show of one run (or of one bare file: the other parts are empty).

    Attributes:
        source: the folder or file it was read from.
        title: shown at the top of the viewer.
        scene, flows, selected_flow, sim, robot: the parts described in the module docstring;
            ``selected_flow`` indexes ``flows`` (None: nothing selected).
        robot_folder: folder a relative ``robot.urdf_path`` is taken from.
        results: the parsed results.json ({} for a bare file).
    """

    source: Path
    title: str
    scene: ScenePointCloud | None = None
    flows: tuple[ObjectFlow, ...] = ()
    selected_flow: int | None = None
    sim: object | None = None  # physflow.sim.recording.SpringMassTrajectory
    robot: RobotTrajectory | None = None
    robot_folder: Path | None = None
    results: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.selected_flow is not None and not 0 <= self.selected_flow < len(self.flows):
            raise RunFormatError(f"{self.source}: selected_flow {self.selected_flow} is outside the "
                                 f"{len(self.flows)} flow candidates")
        if self.scene is None and not self.flows and self.sim is None and self.robot is None:
            raise RunFormatError(f"{self.source}: nothing to show (no {SCENE_FILE}, {FLOWS_DIR}/, {SIM_FILE} "
                                 f"or {ROBOT_FILE})")

    @property
    def duration(self) -> float:
        """Seconds covered by the longest timed part (flows, sim, robot); 0 for a static record."""
        parts = [f.duration for f in self.flows]
        parts += [p.duration for p in (self.sim, self.robot) if p is not None]
        return max(parts, default=0.0)

    @property
    def max_fps(self) -> float:
        """The highest frame rate among the timed parts (the timeline's resolution); 30 if none."""
        rates = [f.fps for f in self.flows] + [p.fps for p in (self.sim, self.robot) if p is not None]
        return max(rates, default=30.0)


def _open_npz(path):
    path = Path(path)
    if not path.is_file():
        raise RunFormatError(f"{path}: file not found")
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise RunFormatError(f"{path}: not a readable .npz file ({err})") from None


def _require_keys(path, data, keys) -> None:
    missing = [k for k in keys if k not in data.files]
    if missing:
        raise RunFormatError(f"{path}: missing keys {missing} (has {sorted(data.files)})")


def _load_part(loader, path: Path):
    """Call a part's loader, turning its format errors into RunFormatError naming the file."""
    from physflow.sim.recording import TrajectoryFormatError

    try:
        return loader(path)
    except (FlowFormatError, TrajectoryFormatError, RobotTrajectoryFormatError, RunFormatError) as err:
        text = str(err)
        raise RunFormatError(text if str(path) in text else f"{path}: {text}") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        raise RunFormatError(f"{path}: could not be read ({type(err).__name__}: {err})") from None


def _read_results(path: Path) -> dict:
    try:
        results = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as err:
        raise RunFormatError(f"{path}: could not be read ({err})") from None
    except json.JSONDecodeError as err:
        raise RunFormatError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(results, dict):
        raise RunFormatError(f"{path}: expected a JSON object, got {type(results).__name__}")
    version = results.get("layout_version", RUN_LAYOUT_VERSION)
    if version != RUN_LAYOUT_VERSION:
        raise RunFormatError(f"{path}: layout_version {version!r}, this physflow reads {RUN_LAYOUT_VERSION}")
    selected = results.get("selected_flow")
    if selected is not None and (isinstance(selected, bool) or not isinstance(selected, int)):
        raise RunFormatError(f"{path}: selected_flow must be an integer or null, got {selected!r}")
    if "task" in results and not isinstance(results["task"], str):
        raise RunFormatError(f"{path}: task must be a string, got {results['task']!r}")
    candidates = results.get("candidates", [])
    if not isinstance(candidates, list) or not all(isinstance(c, dict) for c in candidates):
        raise RunFormatError(f"{path}: candidates must be a list of objects, got {candidates!r:.80}")
    return results


def candidate_captions(results: dict) -> list[list[str]]:
    """Per entry of ``results["candidates"]``, the lines of ``candidate_caption`` (the verdict the
    flow images show): the generator's label of the video is added where it called it
    implausible, so the two verdicts are never mixed up."""
    entries = results.get("candidates", [])
    chosen = next((c for c in entries if c.get("selected")), None)
    out = []
    for i, c in enumerate(entries):
        if "selected" not in c:  # written before the verdict was recorded: label and cost only
            out.append([f"#{i} {c.get('label', '?')}" + ("" if c.get("score") is None else f": cost {c['score']:.3g}")])
            continue
        lines = candidate_caption(
            int(c.get("index", i)), str(c.get("label", "?")), cost=c.get("score"),
            failed_checks=c.get("selector_checks") or (), selected=bool(c.get("selected")),
            selected_index=None if chosen is None else chosen.get("index"),
            selected_cost=None if chosen is None else chosen.get("score"), error=c.get("error"))
        if c.get("video_label_plausible") is False:
            lines.append("video generated as implausible")
        out.append(lines)
    return out


def flow_layer_labels(record: "RunRecord") -> list[str]:
    """The viewer's name of each flow in ``record.flows``: ``Flow i``, with the candidate it came
    from (``#k label``, from results.json) where known, and ``(selected)`` on the selected one."""
    origin = {c.get("flow_index"): f"#{c.get('index')} {c.get('label')}" for c in record.results.get("candidates", [])
              if isinstance(c.get("flow_index"), int)}
    return [f"Flow {i}" + (f": {origin[i]}" if i in origin else "") + (" (selected)" if i == record.selected_flow else "")
            for i in range(len(record.flows))]


def _flow_files(folder: Path) -> list[Path]:
    flows_dir = folder / FLOWS_DIR
    if not flows_dir.exists():
        return []
    if not flows_dir.is_dir():
        raise RunFormatError(f"{flows_dir}: expected a folder of {candidate_file_name(0)}, ... files")
    found = {int(m.group(1)): p for p in flows_dir.iterdir() if (m := _CANDIDATE_RE.match(p.name))}
    missing = [i for i in range(len(found)) if i not in found]
    if missing:
        raise RunFormatError(f"{flows_dir}: candidate indices must run 0..{len(found) - 1}; "
                             f"missing {candidate_file_name(missing[0])} (found {sorted(found)})")
    return [found[i] for i in range(len(found))]


def load_run(folder: str | os.PathLike) -> RunRecord:
    """Read a run folder; raises RunFormatError naming the missing or malformed file."""
    from physflow.sim.recording import SpringMassTrajectory

    folder = Path(folder)
    if not folder.is_dir():
        raise RunFormatError(f"{folder}: no such run folder")
    results_path = folder / RESULTS_FILE
    if not results_path.is_file():
        raise RunFormatError(f"{folder}: not a complete run folder (no {RESULTS_FILE})")
    results = _read_results(results_path)
    scene = _load_part(ScenePointCloud.load, folder / SCENE_FILE) if (folder / SCENE_FILE).exists() else None
    flows = tuple(_load_part(ObjectFlow.load, p) for p in _flow_files(folder))
    sim = _load_part(SpringMassTrajectory.load, folder / SIM_FILE) if (folder / SIM_FILE).exists() else None
    robot = _load_part(RobotTrajectory.load, folder / ROBOT_FILE) if (folder / ROBOT_FILE).exists() else None
    selected = results.get("selected_flow")
    if selected is not None and not 0 <= selected < len(flows):
        raise RunFormatError(f"{results_path}: selected_flow {selected} is outside the {len(flows)} "
                             f"candidates in {folder / FLOWS_DIR}")
    return RunRecord(source=folder, title=results.get("task") or folder.name, scene=scene, flows=flows,
                     selected_flow=selected, sim=sim, robot=robot, robot_folder=folder, results=results)


def load_view_input(path: str | os.PathLike) -> RunRecord:
    """Read whatever ``physflow view`` was given: a run folder, its results.json, or one .npz file.

    A bare .npz is recognised by its keys: a flow (``object_kind``), a spring-mass trajectory or
    saved state (``spring_indices``), a robot trajectory (``joint_positions``) or a scene point
    cloud (``colors``).
    """
    from physflow.sim.recording import SpringMassTrajectory

    path = Path(path)
    if path.is_dir():
        return load_run(path)
    if path.name == RESULTS_FILE:
        return load_run(path.parent)
    if not path.exists():
        raise RunFormatError(f"{path}: no such file or folder")
    if path.suffix != ".npz":
        raise RunFormatError(f"{path}: expected a run folder or a .npz file (flow, sim, robot or scene)")
    with _open_npz(path) as data:
        keys = set(data.files)
    title = path.name
    if "object_kind" in keys:
        return RunRecord(source=path, title=title, flows=(_load_part(ObjectFlow.load, path),), selected_flow=0)
    if "spring_indices" in keys:
        return RunRecord(source=path, title=title, sim=_load_part(SpringMassTrajectory.load, path))
    if "joint_positions" in keys:
        return RunRecord(source=path, title=title, robot=_load_part(RobotTrajectory.load, path),
                         robot_folder=path.parent)
    if "colors" in keys:
        return RunRecord(source=path, title=title, scene=_load_part(ScenePointCloud.load, path))
    raise RunFormatError(f"{path}: not a physflow flow, sim, robot or scene file (keys {sorted(keys)})")


def write_run(folder: str | os.PathLike, *, results: dict, scene: ScenePointCloud | None = None,
              flows=(), selected_flow: int | None = None, sim=None, robot: RobotTrajectory | None = None) -> Path:
    """Write a run folder in the layout above; returns the folder.

    Everything is checked first (types, the selected index, JSON-serialisable results); each file
    is written atomically and results.json last, so a reader never sees a half-written run.
    """
    from physflow.sim.recording import SpringMassTrajectory

    folder = Path(folder)
    flows = tuple(flows)
    if not isinstance(results, dict):
        raise RunFormatError(f"write_run: results must be a dict, got {type(results).__name__}")
    for i, flow in enumerate(flows):
        if not isinstance(flow, ObjectFlow):
            raise RunFormatError(f"write_run: flows[{i}] is a {type(flow).__name__}, expected ObjectFlow")
    if scene is not None and not isinstance(scene, ScenePointCloud):
        raise RunFormatError(f"write_run: scene is a {type(scene).__name__}, expected ScenePointCloud")
    if sim is not None and not isinstance(sim, SpringMassTrajectory):
        raise RunFormatError(f"write_run: sim is a {type(sim).__name__}, expected SpringMassTrajectory")
    if robot is not None and not isinstance(robot, RobotTrajectory):
        raise RunFormatError(f"write_run: robot is a {type(robot).__name__}, expected RobotTrajectory")
    if selected_flow is not None and not 0 <= int(selected_flow) < len(flows):
        raise RunFormatError(f"write_run: selected_flow {selected_flow} is outside the {len(flows)} flows")
    merged = dict(results, layout_version=RUN_LAYOUT_VERSION,
                  selected_flow=None if selected_flow is None else int(selected_flow))
    try:
        text = json.dumps(merged, indent=2, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise RunFormatError(f"write_run: results are not JSON-serialisable ({err})") from None
    # Stale files of an earlier run (e.g. more flow candidates) would be read as part of this one.
    if (folder / RESULTS_FILE).exists() or _flow_files(folder):
        raise RunFormatError(f"write_run: {folder} already holds a run; write into a new folder")
    folder.mkdir(parents=True, exist_ok=True)
    if scene is not None:
        scene.save(folder / SCENE_FILE)
    for i, flow in enumerate(flows):
        flow.save(folder / FLOWS_DIR / candidate_file_name(i))
    if sim is not None:
        sim.save(folder / SIM_FILE)
    if robot is not None:
        robot.save(folder / ROBOT_FILE)
    write_bytes_atomic(folder / RESULTS_FILE, (text + "\n").encode())
    return folder
