"""FlowGenerator: video -> depth -> calibrate -> track -> ground, per candidate, then select.

Every stage is a swappable object (see each module's protocol), the selector included
(:class:`physflow.flow.select.FlowSelector`); the seconds spent in each stage are recorded over
all candidates (NovaFlow's runtime table). A candidate whose flow cannot be extracted (no track
survives, the object leaves the view) is rejected with the reason kept, not silently dropped.
A candidate an external tracker already tracked (:class:`physflow.flow.external.TrackedCandidate`,
e.g. from the NovaFlow server) skips depth and tracking: it is calibrated, placed in the world
and grounded.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physflow.flow.calibrate import CalibrationResult, MedianScaleCalibrator
from physflow.flow.depth import DepthEstimator, NoisyRenderedDepth
from physflow.flow.external import TrackedCandidate, calibrate_tracked, tracks_in_world
from physflow.flow.ground import GroundingReport, ObjectGrounder, SegmentationGrounder, ground_tracks
from physflow.flow.images import candidate_caption, draw_flow_image, write_png_atomic
from physflow.flow.select import FlowSelector, GeometricSelector, PlausibilityScore, TargetRegion
from physflow.flow.track import LucasKanadeTracker, PointTracker
from physflow.flow.types import FlowFormatError, ObjectFlow, Observation, Tracks3D
from physflow.flow.video import VideoSource

STAGES = ("video", "depth", "calibrate", "track", "ground", "select", "images")


@dataclass(frozen=True)
class FlowRequest:
    """What the generator needs besides the video: the object and the real first frame.

    reference_depth: (H, W) [m] real depth of the initial observation (0 = invalid).
    reference_valid: (H, W) bool pixels usable for calibration (e.g. not the robot), or None.
    target: where the object should end up (for selection), or None.
    object_points: (M, 3) [m] the object's points in the initial observation, or None.
    observation: the real first frame and its camera, or None; needed by externally tracked
        candidates (to place them in the world) and by the VLM selector (to draw the flows on).
    """

    object_name: str
    object_kind: str
    instruction: str
    reference_depth: np.ndarray
    table_height: float = 0.0
    reference_valid: np.ndarray | None = None
    target: TargetRegion | None = None
    object_points: np.ndarray | None = None
    observation: Observation | None = None


@dataclass
class CandidateResult:
    """One candidate's outcome: its flow (None if extraction failed, with ``error``)."""

    label: str
    plausible: bool | None
    flow: ObjectFlow | None = None
    tracks: Tracks3D | None = None
    calibration: CalibrationResult | None = None
    grounding: GroundingReport | None = None
    score: PlausibilityScore | None = None
    error: str | None = None
    first_frame: np.ndarray | None = None
    intrinsics: np.ndarray | None = None
    world_to_camera: np.ndarray | None = None


@dataclass
class FlowResult:
    """The selected flow, every candidate, seconds per stage (summed over candidates), images
    (``candidate_<i>.png``, captioned with the selector's verdict and cost, ``candidate_caption``).

    selection: how the selector decided: ``method`` (``geometric`` / ``perceived`` / ``vlm``), ``choice`` (the
    selected candidate's index), ``reason``, ``fallback`` (why a VLM did not decide, or None).
    """

    flow: ObjectFlow
    selected: int
    candidates: list[CandidateResult]
    seconds: dict[str, float] = field(default_factory=dict)
    images: list[Path] = field(default_factory=list)
    selection: dict = field(default_factory=dict)


class FlowGenerator:
    """Chains the stages. Defaults: embedded depth (scale error + noise), median calibration
    with IRLS, LK tracking, segmentation grounding, geometric selection (a
    :class:`GeometricSelector` taking the table, target and object points from the request).
    min_visible and min_track_frames: ``ground_tracks``'s min_visible and min_frames."""

    def __init__(self, video: VideoSource, *, depth: DepthEstimator | None = None,
                 calibrator: MedianScaleCalibrator | None = None, tracker: PointTracker | None = None,
                 grounder: ObjectGrounder | None = None, selector: FlowSelector | None = None,
                 min_visible: float = 0.6, min_track_frames: int | None = None,
                 image_dir: str | Path | None = None) -> None:
        self.video = video
        self.depth = depth if depth is not None else NoisyRenderedDepth()
        self.calibrator = calibrator if calibrator is not None else MedianScaleCalibrator()
        self.tracker = tracker if tracker is not None else LucasKanadeTracker()
        self.grounder = grounder if grounder is not None else SegmentationGrounder()
        self.selector = selector if selector is not None else GeometricSelector()
        self.min_visible, self.min_track_frames, self.image_dir = float(min_visible), min_track_frames, image_dir
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def timed(self, name: str):
        """Context manager adding the seconds spent inside to ``seconds[name]``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - start

    def extract(self, candidate, request: FlowRequest) -> CandidateResult:
        """Depth, calibration, tracking and grounding of one candidate video."""
        if isinstance(candidate, TrackedCandidate):
            return self.extract_tracked(candidate, request)
        video = candidate.video
        result = CandidateResult(candidate.label, candidate.plausible, first_frame=video.rgb[0],
                                 intrinsics=video.intrinsics, world_to_camera=video.world_to_camera)
        try:
            with self.timed("depth"):
                estimated = self.depth.estimate(video)
            with self.timed("calibrate"):
                result.calibration = self.calibrator.calibrate(estimated[0], request.reference_depth,
                                                               request.reference_valid)
                depth = self.calibrator.apply(estimated, result.calibration)
            with self.timed("ground"):
                masks = self.grounder.masks(video, request.object_name)
            with self.timed("track"):
                result.tracks = self.tracker.track(video, depth, masks[0], support_masks=masks)
            with self.timed("ground"):
                result.flow, result.grounding = ground_tracks(
                    result.tracks, masks, object_name=request.object_name, object_kind=request.object_kind,
                    min_visible=self.min_visible, min_frames=self.min_track_frames,
                    source=f"embedded:{candidate.label}")
        except FlowFormatError as err:
            result.error = str(err)
        return result

    def extract_tracked(self, candidate: TrackedCandidate, request: FlowRequest) -> CandidateResult:
        """Calibration, placement in the world and grounding of an externally tracked candidate."""
        obs = request.observation
        if obs is None:
            raise ValueError("FlowRequest.observation: needed to place externally tracked candidates in the world")
        result = CandidateResult(candidate.label, candidate.plausible, first_frame=obs.rgb,
                                 intrinsics=obs.intrinsics, world_to_camera=obs.world_to_camera,
                                 error=candidate.error)
        if candidate.error is not None:
            return result
        try:
            with self.timed("calibrate"):
                result.calibration = calibrate_tracked(candidate, obs, request.reference_depth,
                                                       request.reference_valid, self.calibrator)
            with self.timed("track"):
                result.tracks = tracks_in_world(candidate, result.calibration, obs)
            with self.timed("ground"):
                result.flow, result.grounding = ground_tracks(
                    result.tracks, candidate.masks, object_name=request.object_name,
                    object_kind=request.object_kind, min_visible=self.min_visible,
                    min_frames=self.min_track_frames, source=f"{candidate.source}:{candidate.label}")
        except FlowFormatError as err:
            result.error = str(err)
        return result

    def generate(self, request: FlowRequest, *, on_candidate=None) -> FlowResult:
        """Run every candidate through the stages and select one; raises if none yields a flow.

        on_candidate: called with each ``CandidateResult`` once its stages have run (progress).
        """
        self.seconds = defaultdict(float)
        results: list[CandidateResult] = []
        stream = iter(self.video.candidates())
        while True:
            with self.timed("video"):
                candidate = next(stream, None)
            if candidate is None:
                break
            results.append(self.extract(candidate, request))
            if results[-1].flow is not None:  # keep what selection and images need, not the video
                results[-1].tracks = None
            if on_candidate is not None:
                on_candidate(results[-1])
        usable = [i for i, r in enumerate(results) if r.flow is not None]
        if not usable:
            reasons = "; ".join(f"{r.label}: {r.error}" for r in results)
            raise FlowFormatError(f"FlowGenerator: no candidate yielded a flow ({reasons})")
        with self.timed("select"):
            selection = self.selector.select([results[i].flow for i in usable], request)
            best, scores = selection
            for i, s in zip(usable, scores):
                results[i].score = s
        images: list[Path] = []
        if self.image_dir is not None:
            with self.timed("images"):
                chosen = results[usable[best]]
                for i in usable:  # numbered by candidate index, as ``selected`` is
                    r = results[i]
                    caption = candidate_caption(i, r.label, cost=r.score.cost, failed_checks=r.score.reasons,
                                                selected=i == usable[best], selected_index=usable[best],
                                                selected_cost=chosen.score.cost)
                    img = draw_flow_image(r.first_frame, r.flow, r.intrinsics, r.world_to_camera, label=caption)
                    images.append(write_png_atomic(Path(self.image_dir) / f"candidate_{i}.png", img))
        chosen = usable[best]
        record = {"method": selection.method, "choice": chosen, "reason": selection.reason,
                  "fallback": selection.fallback}
        return FlowResult(results[chosen].flow, chosen, results, dict(self.seconds), images, record)
