"""``runway-nav process``: a log in, a trajectory, plots and a report out.

Per log: read it (:func:`tools.logdata.load_log`), find the runway lines in its images
(:mod:`vision.detect`) or take the log's own ``RunwayLines``, run the error-state filter and
its smoother (:func:`fusion.pipeline.run_filter`), and write into the output folder:

* ``result.mcap``: filtered and smoothed IMU poses with covariance, the vision-only fixes, the
  detected lines as Foxglove image annotations (raw pixels, over the log's images), and one
  ``FilterDiagnostics`` per update (innovation, NIS, gating);
* ``trajectory.tum`` (smoothed) and ``trajectory_filter.tum`` (filtered), IMU pose in ``w``;
* ``estimates.csv``: per frame, filtered and smoothed state with 1σ;
* ``summary.json``: frames, detections and why not, updates accepted / gated, samples dropped,
  timings; against the log's ground truth when it has one: RMSE per axis over the run and the
  final 30 s, NEES, NIS;
* ``trajectory.png``, ``errors.png`` (with ±3σ), ``nis.png``, ``detections.png``.

Detection, by default (``single_pass``), is one pass over the frames in order: acquisition
from images alone until the lines start the filter, then each frame tracked where the running
filter predicts the runway (:mod:`tools.single_pass`), the frames decoded and tracked in the
``--jobs`` workers while the filter runs here. With ``single_pass = false`` it is two passes: a
first from images alone (acquisition, then tracking from a constant-velocity track of the
frames' poses, forward and, if the configuration asks, backward from each lock; its next
acquisitions run ahead in the workers), filtered and smoothed, then every frame again from the
smoother (``guided_pass``), split over the workers.

The configuration is TOML (:class:`ProcessConfig`), strictly validated; ``--print-config``
prints the defaults as a file this command accepts.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import json
import math
import multiprocessing
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from data.errors import LogError
from data.export import write_tum
from data.mcap_writer import RUNWAY_FRAME, LogWriter
from data.prefetch import DecodeAhead
from fusion.config import FilterConfig
from fusion.earth import EarthModel
from fusion.errors import FusionError
from fusion.ins import Strapdown
from fusion.measurements import CameraRig
from fusion.metrics import summarize
from fusion.pipeline import run_filter, vision_fixes
from fusion.results import FilterResult, StateHistory
from tools.configfile import ConfigError, build, check, dump_toml, load_toml
from tools.logdata import LogData, load_log
from tools.sim.scenario import EarthConfig
from vision.detect import (
    CORRELATED_ERRORS,
    ApproachPrior,
    CameraRotations,
    Detection,
    DetectorConfig,
    LineTracker,
    MotionModel,
    PoseTrack,
    acquire,
    distort_ideal,
)
from vision.detect.warmup import warm_up
from vision.errors import VisionError
from vision.lines import ImageLine, RunwayLines
from vision.pose import solve_pose
from vision.runway import Runway
from vision.uncertainty import PoseEstimate, estimate_pose

LineSource = Literal["auto", "log", "detect"]


@dataclass(frozen=True)
class TopicsConfig:
    """Topic per kind; empty: found by message type."""

    imu: str = ""
    image: str = ""
    camera_info: str = ""
    runway_lines: str = ""
    truth: str = ""

    def as_request(self) -> dict[str, str]:
        named = {"imu": self.imu, "image": self.image, "camera_info": self.camera_info,
                 "runway_lines": self.runway_lines, "pose": self.truth}
        return {k: v for k, v in named.items() if v}


@dataclass(frozen=True)
class RunwaySpec:
    """The runway: its size, or four surveyed corners in ``w`` (threshold-left,
    threshold-right, far-right, far-left), metres."""

    length_m: float = 0.0
    width_m: float = 0.0
    corners_m: tuple[tuple[float, float, float], ...] = ()

    def validate(self) -> None:
        if self.corners_m:
            check(len(self.corners_m) == 4, "runway.corners_m", "four [x, y, z] corners")
        else:
            check(self.length_m > 0 and self.width_m > 0, "runway",
                  "give the runway's size (--runway-length and --runway-width, or length_m and "
                  "width_m in [runway]) or its surveyed corners_m")

    def build(self) -> Runway:
        self.validate()
        if self.corners_m:
            return Runway.from_corners(np.asarray(self.corners_m, float))
        return Runway.from_dimensions(self.length_m, self.width_m)


@dataclass(frozen=True)
class MountingSpec:
    """The camera on the IMU when the log's ``/tf_static`` does not say: the camera centre in
    the IMU frame (m) and ``C_b^c`` as ZYX Euler angles of the camera axes (deg)."""

    lever_arm_m: tuple[float, float, float] | None = None
    camera_zyx_deg: tuple[float, float, float] | None = None

    def matrices(self) -> tuple[NDArray, NDArray] | None:
        if self.lever_arm_m is None or self.camera_zyx_deg is None:
            return None
        return (Rotation.from_euler("ZYX", self.camera_zyx_deg, degrees=True).as_matrix(),
                np.asarray(self.lever_arm_m, float))


@dataclass(frozen=True)
class ProcessConfig:
    """Everything ``process`` takes from a config file."""

    lines: LineSource = "auto"  # auto: the log's RunwayLines when it has them, else detect
    #: detect a second time with the smoothed poses as the tracking prior: every frame after a
    #: first pass from images alone; with ``single_pass``, the frames searched from images alone
    #: inside the smoother's span (after the guided search lost the runway and acquired it
    #: again; those before the filter started lie outside it)
    guided_pass: bool = True
    #: with the guided pass, the first pass searches every this-many-th frame: it only gives
    #: the second pass its prior. 2 cost nothing over 4 seeds of the default approach (the
    #: smoothed RMSE of the last 30 s 0.21 / 2.27 / 0.58 m against 0.25 / 2.43 / 0.59 m with
    #: every frame, ``python -m tools.bench_filter detected --seeds 4 --process-config F``),
    #: and halved the first pass's time (4.2 → 2.1 s, ``python -m tools.bench_process``)
    first_pass_every: int = 2
    #: with the guided pass and the gyro, while the first pass tracks a lock it looks at every
    #: this-many-th frame (of the log's, like ``first_pass_every``, which applies while it
    #: acquires; :func:`first_pass_rates`): the gyro-aided pose track predicts 0.2 s ahead as
    #: well as 0.1 s, and the second pass tracks every frame from the smoother anyway. 4 takes
    #: the first pass from 3.98 to 2.74 s on the default log (``python -m tools.bench_process``),
    #: and the second pass's hazy lines then sample their noise through other windows: over
    #: 16 hazy seeds the paper's design's smoothed RMSE went from 0.168 / 0.73 / 0.516 to
    #: 0.218 / 0.69 / 0.629 m (worse on 9 seeds, better on 7), the tightly coupled mode's from
    #: 0.091 / 0.58 / 0.226 to 0.087 / 0.55 / 0.212, and clear air was alike over 4 seeds
    #: (``python -m tools.bench_filter detected --seeds 16 --window 20 --render haze
    #: --process-config F``, F holding ``first_pass_track_every = 4``; docs/BENCHMARKS.md). The
    #: default mode's hazy figures being worse, 2 stays the default
    first_pass_track_every: int = 2
    #: detect the frames once, in order, each from the running filter's prediction
    #: (:mod:`tools.single_pass`), instead of a first pass from images alone and a second
    #: guided by its smoother (``guided_pass``). On the default log 3.6-3.9 s instead of
    #: 4.7-4.9 s with ``--jobs 2`` (``runway-nav process L ... --jobs 2``, its ``timings_s``;
    #: ``python -m tools.bench_process`` gives the same ratio); over 16 hazy seeds the
    #: paper's design's smoothed RMSE of the last 20 s 0.153 / 0.716 / 0.507 m against
    #: 0.176 / 0.675 / 0.708 (height −0.16 ± 0.07 m paired), its NEES 1.5 / 1.8 / 2.6 against
    #: 2.0 / 2.3 / 3.3; the tightly coupled mode's 0.069 / 0.651 / 0.219 against 0.084 / 0.597 /
    #: 0.243; 8 clear seeds alike (``python -m tools.bench_filter detected --seeds 16 --window
    #: 20 --render haze --process-config F``, F holding ``single_pass = false``;
    #: docs/BENCHMARKS.md)
    single_pass: bool = True
    #: also track each first-pass lock backward in time, into the frames before it (beyond
    #: ``acquisition_range_m``; the two passes only, ``single_pass = false``). Off:
    #: on the default approach the lines then reach 2.57 km and are right (95 % within 0.5 px),
    #: but the filter's model of their errors does not hold that far out: the smoothed height
    #: of the last 30 s was 2.6 m off instead of 0.17 m (docs/BENCHMARKS.md)
    track_back: bool = False
    #: the first pass acquires the runway only this close to its threshold (m; the detector
    #: itself reaches 3 km). The lines' fixes share a range bias of −0.2 to −0.3 % beyond 1.5 km
    #: (``python -m tools.bench_detect fix-bias``) that the filter's model of their errors does
    #: not hold: locking at 2.5 km instead of 2.2 took the paper's design's smoothed along-track
    #: / height RMSE of the last 30 s from 2.5 / 0.6 to 4.0 / 1.6 m over four seeds (``python -m
    #: tools.bench_filter detected --seeds 4 [--acquisition-range 15000]``). 2.3 km served while
    #: acquisition missed most frames beyond 2.2 km; now that it finds them, the lock comes at
    #: the limit, and over the final 20 s (which every variant's lines cover, ``--window 20``)
    #: 2 km against 2.3 gives the paper's design 0.155 / 0.94 / 0.241 m against 0.257 / 1.45 /
    #: 0.557 in clear air and 0.180 / 0.60 / 0.255 against 0.230 / 0.71 / 0.675 in haze; the
    #: tightly coupled mode 0.047 / 0.68 / 0.099 against 0.032 / 0.84 / 0.127 (clear) and
    #: 0.166 / 0.48 / 0.234 against 0.142 / 1.01 / 0.230 (haze; docs/BENCHMARKS.md)
    acquisition_range_m: float = 2000.0
    #: acquisition refuses a runway whose threshold stripes, where wide enough to see, match
    #: the Annex 14 pattern less than this (:attr:`vision.detect.ApproachPrior.min_match`);
    #: 0 for a runway with other threshold markings
    acquisition_min_match: float = ApproachPrior.min_match
    topics: TopicsConfig = field(default_factory=TopicsConfig)
    runway: RunwaySpec = field(default_factory=RunwaySpec)
    earth: EarthConfig = field(default_factory=EarthConfig)
    mounting: MountingSpec = field(default_factory=MountingSpec)
    filter: FilterConfig = field(default_factory=FilterConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)

    def __post_init__(self) -> None:
        check(self.acquisition_range_m > ApproachPrior().range_m[0], "acquisition_range_m",
              f"must exceed {ApproachPrior().range_m[0]:g} m, got {self.acquisition_range_m:g}")
        for name in ("first_pass_every", "first_pass_track_every"):
            value = getattr(self, name)
            check(type(value) is int and value >= 1, name,
                  f"must be an integer >= 1, got {value!r}")
        check(not (self.track_back and self.single_pass), "track_back",
              "tracks the first pass's locks backward, which only the two passes have: set "
              "single_pass = false with it")
        check(0.0 <= self.acquisition_min_match < 1.0, "acquisition_min_match",
              f"must be in [0, 1) (0 disables it), got {self.acquisition_min_match:g}")
        try:  # also where the log's own lines leave the detector unused
            self.detector.validate()
        except VisionError as exc:
            raise ConfigError(str(exc)) from exc

    @property
    def approach_prior(self) -> ApproachPrior:
        """The acquisition's approach envelope, out to :attr:`acquisition_range_m`, with
        :attr:`acquisition_min_match`."""
        near = ApproachPrior().range_m[0]
        return ApproachPrior(range_m=(near, self.acquisition_range_m),
                             min_match=self.acquisition_min_match)


def load_config(path: str | Path | None) -> ProcessConfig:
    if path is None:
        return ProcessConfig()
    try:
        return build(ProcessConfig, load_toml(path), "")
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def print_config() -> str:
    return ("# runway-nav process configuration (the defaults). Every key is optional.\n"
            + dump_toml(ProcessConfig()))


# -- detection ---------------------------------------------------------------------------------

NOT_SEARCHED = ("not searched by the first pass (it takes every first_pass_every-th frame "
                "while it acquires, every first_pass_track_every-th while it tracks)")
#: frames decoded ahead of the detector on a thread (:class:`data.prefetch.DecodeAhead`; 0: none)
DECODE_AHEAD = 4


@dataclass
class FrameLines:
    """Per frame: the lines (None: none) and why not, and the detection's quality."""

    lines: list[RunwayLines | None]
    reasons: list[str]
    quality: NDArray[np.float64]
    #: "log", or where the detection searched: "detect" (images alone), "detect (guided by ...)"
    source: str
    detect_s: float = 0.0


@dataclass
class _Lock:
    """A stretch of tracked frames: its first frame, and the track as it stood after up to
    :attr:`FrameDetector.BACK_FROM` of them (``at``), from which it is run backward."""

    first: int
    at: int
    track: PoseTrack


class FrameDetector:
    """Lines frame after frame from images alone: acquisition until three consecutive frames
    agree on the runway (a false acquisition rarely repeats itself), then tracking from the
    prediction of a constant-velocity filter on the frames' poses
    (:class:`vision.detect.PoseTrack`) as long as the frames' poses agree with it."""

    CONFIRM = 3
    #: a tracked frame without lines, or whose pose the track's gate rejects (an edge caught
    #: partly on a neighbouring feature), is dropped, and the track coasts to the next frame, up
    #: to this many frames in a row; then acquisition starts again
    MAX_COAST = 5
    #: after a failed acquisition, frames skipped before the next try (acquisition costs ten
    #: tracking steps; a runway not found in one frame is rarely found in the next), doubled
    #: after each further failure up to MAX_RETRY_EVERY: far out, where the runway is too small
    #: to acquire for tens of seconds, the tries would cost most of the pass
    RETRY_EVERY = 4
    MAX_RETRY_EVERY = 16
    #: each lock is also tracked backward in time (:meth:`track_back`), from the track as it
    #: stood this many frames after the lock (its velocity and rates learnt): the frames before
    #: a lock, where acquisition failed (the runway too small for it, beyond 2 km) or a chunk
    #: of frames began, are tracked from a prediction as well
    BACK_FROM = 20

    def __init__(self, camera, runway: Runway, config: DetectorConfig,
                 motion: MotionModel | None = None, keep_locks: bool = False,
                 rotations: CameraRotations | None = None,
                 prior: ApproachPrior | None = None,
                 ahead: AcquisitionsAhead | None = None) -> None:
        """``keep_locks``: keep each lock's track for :meth:`track_back`; ``rotations``: the
        camera's rotation between frames from the log's gyro, which then turns the track's
        attitude from frame to frame (see :meth:`predict`); ``prior``: the approach envelope
        acquisition accepts (:class:`vision.detect.ApproachPrior`); ``ahead``: acquisitions
        run ahead in worker processes, taken where they ran for the frame tried (the frame's
        index given with it)."""
        self.camera, self.runway, self.config = camera, runway, config
        self.prior = prior
        self.ahead = ahead
        self.keep_locks = keep_locks
        self.rotations = rotations
        self.motion = motion if motion is not None else MotionModel()
        self.tracker = LineTracker(camera, runway, config)
        self.pose: tuple[NDArray, NDArray] | None = None  # the last acquisition's
        self.track: PoseTrack | None = None
        self.confirmations = 0
        self.confirmed: list[tuple[RunwayLines, float]] = []  # those acquisitions' lines, times
        self.skip = 0
        self.failures = 0  # consecutive failed acquisitions
        self.coasted = 0  # consecutive tracked frames dropped
        self.frame = -1  # the index of the frame last seen
        self.locks: list[_Lock] = []
        self.acquisitions = 0  # tries so far

    def __call__(self, image, t: float, index: int | None = None
                 ) -> tuple[RunwayLines | None, str, float]:
        """The lines of the frame ``image`` taken at ``t`` (s), why there are none, and the
        detection's quality; ``index``: the frame's in the log, by which an acquisition run
        ahead for it is found (:attr:`ahead`)."""
        self.frame += 1
        if self.track is not None:  # a frame missing or damaged coasts like one without lines
            det, reason = self._track(image, t)
            if det is not None:
                self.coasted = 0
                if self.locks and self.frame - self.locks[-1].first <= self.BACK_FROM:
                    self.locks[-1].at, self.locks[-1].track = self.frame, copy.deepcopy(self.track)
                return det.lines, "found", det.quality
            if self.coasted < self.MAX_COAST:
                self.coasted += 1
                return None, f"tracking: {reason}", 0.0
            self._lose()
        if image is None:
            self._lose()
            return None, "no image", 0.0
        try:
            if self.skip > 0:  # not even decoded
                self.skip -= 1
                return None, "not searched (acquisition failed on a recent frame)", 0.0
            self.acquisitions += 1
            det = (self.ahead.take(index) if self.ahead is not None and index is not None
                   else None)
            if det is None:  # none ran ahead for this frame
                det = acquire(image.gray(), self.camera, self.runway, self.config, self.prior)
        except (LogError, VisionError) as exc:
            self._lose()
            return None, str(exc), 0.0
        pose = self._pose_of(det)
        if pose is None:
            self._lose()
            self.skip = self._retry_interval(self.failures) - 1
            self.failures += 1
            return None, det.reason or "no pose", 0.0
        self.failures = 0
        agree = self.pose is not None and self._continuous(self.pose, pose)
        self.confirmations = self.confirmations + 1 if agree else 1
        self.confirmed = [*self.confirmed, (det.lines, t)] if agree else [(det.lines, t)]
        self.pose = pose
        if self.confirmations < self.CONFIRM:
            return None, "acquiring", 0.0
        try:
            self.track = self._track_from(self.confirmed)
        except VisionError as exc:
            self._lose()
            return None, str(exc), 0.0
        if self.keep_locks:
            self.locks.append(_Lock(self.frame, self.frame, copy.deepcopy(self.track)))
        return det.lines, "found", det.quality

    @property
    def passing_over(self) -> int:
        """How many of the next frames an acquisition backing off will not look at."""
        return self.skip if self.track is None else 0

    def upcoming_tries(self, n: int) -> list[int]:
        """The next ``n`` calls at which this detector acquires if no acquisition finds the
        runway until then (1: the next call): none while it tracks, the calls left to confirm
        a runway just found, else the tries of the back-off (:attr:`RETRY_EVERY`)."""
        if self.track is not None:
            return []
        if self.confirmations:
            return list(range(1, min(n, self.CONFIRM - self.confirmations) + 1))
        tries, at, failures = [], self.skip + 1, self.failures
        while len(tries) < n:
            tries.append(at)
            at += self._retry_interval(failures)
            failures += 1
        return tries

    def _retry_interval(self, failures: int) -> int:
        """Calls from a failed acquisition to the next try after ``failures`` failures before
        it (:attr:`RETRY_EVERY`, doubled up to :attr:`MAX_RETRY_EVERY`)."""
        return min(self.RETRY_EVERY << failures, self.MAX_RETRY_EVERY)

    def track_back(self, images: list, stamps: NDArray, results: list) -> list:
        """``results`` (this detector's, frame by frame over ``images``) with the frames before
        each lock tracked backward in time from it (:attr:`BACK_FROM`), down to the previous
        frame with lines, until :attr:`MAX_COAST` frames in a row have none (the detector
        must keep its locks)."""
        if not self.keep_locks:
            raise ValueError("track_back needs a FrameDetector made with keep_locks=True")
        out = list(results)
        for lock in self.locks:
            back = lock.track.reversed()
            for k in range(lock.at - 1, lock.first - 1, -1):  # the lock's own frames again
                self.predict(back, float(stamps[k]), backward=True)
                if out[k][0] is not None and out[k][0].has_triangle:
                    with contextlib.suppress(VisionError):
                        back.update(self._estimate(out[k][0]))
            misses = 0
            k = lock.first - 1
            while k >= 0 and out[k][0] is None and misses <= self.MAX_COAST:
                self.predict(back, float(stamps[k]), backward=True)
                det = self._track_with(back, images[k])
                if det is None:
                    misses += 1
                else:
                    out[k], misses = (det.lines, "found (tracked back from a later lock)",
                                      det.quality), 0
                k -= 1
        return out

    def _track_with(self, track: PoseTrack, image) -> Detection | None:
        """The frame's lines from ``track``'s prediction (at the frame's time), the track
        updated with their pose; None where there are none or the gate refuses them."""
        if image is None:
            return None
        try:
            det = self.tracker.track(image.gray(), track.R_cw, track.position_w,
                                     self.search_covariance(track))
            if not det.found or not det.lines.has_triangle:
                return None
            taken = track.update(self._estimate(det.lines))
        except (LogError, VisionError):
            return None
        return det if taken else None

    def _estimate(self, lines: RunwayLines) -> PoseEstimate:
        """The frame's pose for the pose track, with the lines' covariance for a filter
        (``ImageLine.for_filter``): the track averages frames as a filter does."""
        return estimate_pose(lines.for_filter(), self.camera.ideal, self.runway)

    def _lose(self) -> None:
        self.pose, self.track, self.confirmations, self.coasted = None, None, 0, 0
        self.confirmed = []

    def _track_from(self, confirmed: list[tuple[RunwayLines, float]]) -> PoseTrack:
        """The pose track of a lock, run through the acquisitions that confirmed it (oldest
        first): it starts with their rates, where a track from the last frame alone starts at
        rest. Weaving at 4°/s the image moves 4 px a frame 2 km out, more than a far edge's
        search window (a share of the runway's width), and the first frame tracked after the
        lock caught the shoulder. A confirmation the gate refuses leaves the last frame alone."""
        estimates = [(self._estimate(lines), t) for lines, t in confirmed]
        track = PoseTrack(estimates[0][0], estimates[0][1], self.motion)
        for estimate, t in estimates[1:]:
            self.predict(track, t)
            if not track.update(estimate):
                return PoseTrack(estimates[-1][0], estimates[-1][1], self.motion)
        return track

    def predict(self, track: PoseTrack, t: float, backward: bool = False) -> None:
        """``track`` moved to the frame time ``t`` (a reversed track's clock runs at ``-t``),
        turned by the gyro's rotation where :attr:`rotations` covers the step: the camera
        weaves faster than a few frames' poses measure its rate (at a lock, from three
        confirming frames, the next frames' edges were predicted up to 1.4 px off at 2.2 km,
        0.6 px gyro-aided, where the search window is 2 px wide and the shoulder's outer edge
        lies just beyond it: ``python -m tools.bench_detect lock``)."""
        now = -track.t if backward else track.t
        step = None if self.rotations is None else self.rotations.between(now, t)
        track.predict(-t if backward else t, step)

    def _track(self, image, t: float) -> tuple[Detection | None, str]:
        """The frame's detection from the track's prediction, or None and why not."""
        track = self.track
        self.predict(track, t)
        if image is None:
            return None, "no image"
        try:
            det = self.tracker.track(image.gray(), track.R_cw, track.position_w,
                                     self.search_covariance(track))
        except (LogError, VisionError) as exc:
            return None, str(exc)
        if not det.found:
            return None, det.reason or "no lines"
        if not det.lines.has_triangle:
            # the threshold out of view: no single-frame pose, the track coasts on it
            # (the last metres; the guided pass then follows the filter)
            return det, "found"
        try:
            estimate = self._estimate(det.lines)
        except VisionError as exc:
            return None, f"no pose from the lines ({exc})"
        if not track.update(estimate):
            return None, "the frame's pose is far from the track's prediction"
        return det, "found"

    def search_covariance(self, track: PoseTrack) -> NDArray[np.float64]:
        """The pose covariance the tracker searches with: the track's, plus a floor of 1 mrad,
        1 m across, 1 m + 1 % of the range along the track, and down 1 m + 1 % of the range
        fading to 1 m at 1.5 km.

        The track averages frames whose errors are correlated, so it can be confidently wrong:
        near the threshold, where a stopway's chevron 10 m before it is resolved, a search as
        tight as the track held on to the chevron or lost the threshold (the prior outweighed
        the candidates' own evidence, the bars' band); the loose height opens the threshold's
        window there. Far out the same looseness caught other features, the shoulder's and the
        taxiway's, and ended the backward tracking at 2.2 km. On the default log's first pass
        (frames with lines, more than 2 px off): the track's covariance alone 586, 20 (forward
        only); 2 mrad and 1 m + 1 % in every direction 625, 1 (the first lines 2.22 km out);
        this floor 723, 1 (2.57 km). JPEG frames tracked from 1.55, 0.85 and 0.67 km: 1, 0 and 2
        frames off (the isotropic floor 0, 12, 1; none 19, 2, 1)."""
        distance = float(np.linalg.norm(track.position_w - self.runway.corners_w[:2].mean(axis=0)))
        across, along = 1.0, 1.0 + 0.01 * distance
        down = 1.0 + 0.01 * distance * max(0.0, 1.0 - distance / 1500.0)
        floor = np.zeros((6, 6))
        floor[:3, :3] = np.eye(3) * 1e-3**2
        R_wr = self.runway.R_wr  # the runway's own axes: across, along, down
        floor[3:, 3:] = R_wr @ np.diag([across**2, along**2, down**2]) @ R_wr.T
        return track.pose_covariance + floor

    def _continuous(self, a, b) -> bool:
        """Two acquisitions' poses 1/20 s or so apart, each solved from one frame's lines: within
        6 % of the range + 20 m (a single frame's along-track error is about 20 m per pixel of
        threshold error at 1.3 km) and 3° (a false acquisition is off by far more: half or
        twice the range)."""
        distance = float(np.linalg.norm(a[1] - self.runway.corners_w[:2].mean(axis=0)))
        turn = Rotation.from_matrix(a[0] @ b[0].T).magnitude()
        return (np.linalg.norm(a[1] - b[1]) < 0.06 * distance + 20.0
                and turn < math.radians(3.0))

    def _pose_of(self, det: Detection) -> tuple[NDArray, NDArray] | None:
        if not det.found:
            return None
        try:
            pose = solve_pose(det.lines, self.camera.ideal, self.runway)
        except VisionError:
            return None
        return pose.R_cw, pose.position_w


class FilterGuidedDetector:
    """Tracking from the smoother's pose of each frame: the second pass, where the prediction
    comes from the INS and every frame's lines, not from the previous frame's alone."""

    def __init__(self, camera, runway: Runway, config: DetectorConfig, rig: CameraRig,
                 history: StateHistory) -> None:
        self.tracker = LineTracker(camera, runway, config)
        self.rig, self.history = rig, history

    def __call__(self, image, t: float) -> tuple[RunwayLines | None, str, float]:
        if image is None:
            return None, "no image", 0.0
        prior = self._camera_pose(t)
        if prior is None:
            return None, "outside the filtered span", 0.0
        return track_frame(self.tracker, image, prior)

    def covers(self, t: float) -> bool:
        """Whether the smoother's span (with covariance) holds time ``t``."""
        h = self.history
        return h.covariance is not None and h.t[0] <= t <= h.t[-1]

    def _camera_pose(self, t: float):
        h = self.history
        if not self.covers(t):
            return None
        i = int(np.clip(np.searchsorted(h.t, t), 0, len(h.t) - 1))
        return camera_prior(self.rig, h.quaternion[i], h.position_w[i], h.covariance[i])


def track_frame(tracker: LineTracker, image, prior: tuple[NDArray, NDArray, NDArray]
                ) -> tuple[RunwayLines | None, str, float]:
    """Frame ``image`` (a log's image: :meth:`gray` decodes it) tracked from ``prior``
    (:func:`camera_prior`): its lines, "found" or why not, and the detection's quality; an
    image that does not decode gives no lines and says why, as a failed search does."""
    try:
        det = tracker.track(image.gray(), *prior)
    except (LogError, VisionError) as exc:
        return None, str(exc), 0.0
    return det.lines, det.reason or "found", det.quality


def camera_prior(rig: CameraRig, quaternion: NDArray, position_w: NDArray, P: NDArray
                 ) -> tuple[NDArray, NDArray, NDArray]:
    """The tracker's prior from a filter's IMU pose (attitude ``C_b^w`` as a Hamilton
    quaternion, position in ``w``) and its error covariance ``P`` (``[δp, δv, δθ, ...]``):
    ``(R_cw, camera position in w, 6x6 covariance over [δθ_w, δp_w])``, the covariance doubled
    in σ with a margin for the frame's time."""
    C_bw = Rotation.from_quat(quaternion).as_matrix()
    R_cw = rig.R_cb @ C_bw.T
    p_cam = position_w + C_bw @ rig.lever_arm_b
    idx = [6, 7, 8, 0, 1, 2]  # [δθ, δp] of the camera, the lever arm's share neglected
    cov = P[np.ix_(idx, idx)] * 4.0 + np.diag([1e-7] * 3 + [0.01] * 3)  # margin for dt
    return R_cw, p_cam, cov


def first_pass_lines(images: list, stamps: NDArray, camera, runway: Runway,
                     config: DetectorConfig, track_back: bool = False,
                     progress: Progress | None = None, rotations: CameraRotations | None = None,
                     prior: ApproachPrior | None = None, every: int = 1,
                     track_every: int | None = None, workers: Workers | None = None,
                     stop: Callable[[int, list], bool] | None = None, begin: int = 0
                     ) -> list[tuple[RunwayLines | None, str, float]]:
    """:class:`FrameDetector` over consecutive frames, every ``every``-th of them while it
    acquires and every ``track_every``-th (``every`` unless given) while it tracks (the others
    :data:`NOT_SEARCHED`), decoded ahead on a thread (:data:`DECODE_AHEAD`), ``progress``
    updated after each; each lock also tracked backward if ``track_back``, gyro-aided with
    ``rotations``, acquiring inside ``prior``; with ``workers`` (holding these ``images``,
    :func:`worker_pool`), its next tries acquired ahead in them (:class:`AcquisitionsAhead`,
    the same lines). The results are those of frames ``begin`` on (the first searched on the
    cadence, a multiple of ``every``); ``stop(k, results)``, asked after each frame ``k``
    searched, ends the pass there (the results so far returned, up to frame ``k``)."""
    if track_back and begin:
        raise ValueError("track_back needs the pass to begin at the first frame")
    ahead = None if workers is None else AcquisitionsAhead(workers, images, camera, runway,
                                                           config, prior)
    detector = FrameDetector(camera, runway, config, keep_locks=track_back, rotations=rotations,
                             prior=prior, ahead=ahead)
    track_every = every if track_every is None else track_every
    first = -(-begin // every) * every
    results = [(None, NOT_SEARCHED, 0.0)] * (min(first, len(stamps)) - begin)
    with DecodeAhead(images, DECODE_AHEAD, every) as frames, \
            ahead if ahead is not None else contextlib.nullcontext():
        if ahead is not None:  # the first frame is the first call
            ahead.expect_after(detector, first - every, every)
        for k in range(first, len(stamps)):
            step = every if detector.track is None else track_every
            if k % step:
                results.append((None, NOT_SEARCHED, 0.0))
            else:
                # frames an acquisition backing off passes over are not decoded
                results.append(detector(frames.take(k, detector.passing_over * every, step),
                                        float(stamps[k]), k))
                if ahead is not None:
                    ahead.expect_after(detector, k, every)
                if stop is not None and stop(k, results):
                    break
            if progress:
                progress.update(begin + len(results))
    return detector.track_back(images, stamps, results) if track_back else results


class AcquisitionsAhead:
    """The first pass's next acquisitions, run ahead in worker processes.

    Before the runway can be acquired (far out, for tens of seconds) the first pass tries
    again and again, and those tries are about half its time: 20 of about 100 ms each on the
    default log, one after another while the second core idled. Each is independent of the
    others (a function of its frame alone), and a detector that keeps failing knows which
    frames it will try next (:meth:`FrameDetector.upcoming_tries`): :meth:`expect` has the
    pool's workers (:func:`worker_pool`, which hold the same images) acquire those frames,
    ``depth`` at a time, and drops the ones no longer expected. :meth:`take` gives a frame's
    detection from its worker, raising what the worker raised (the same detection as one made
    here), or None where none ran ahead."""

    def __init__(self, workers: Workers, images: list, camera, runway: Runway,
                 config: DetectorConfig, prior: ApproachPrior | None) -> None:
        self.pool, self.depth, self.images = workers.pool, workers.jobs, images
        self.camera, self.runway, self.config, self.prior = camera, runway, config, prior
        self._pending: dict[int, Future] = {}

    def expect_after(self, detector: FrameDetector, frame: int, every: int) -> None:
        """Acquire ahead the frames ``detector`` will try after its call on log frame ``frame``
        (-``every`` before its first call), its calls ``every`` frames apart while it acquires."""
        self.expect([frame + o * every for o in detector.upcoming_tries(self.depth)])

    def expect(self, indices: list[int]) -> None:
        """Acquire the frames ``indices`` (the log's; the first ``depth`` of those it has an
        image for) ahead; the ones expected before and not now are cancelled where they have
        not started."""
        wanted = [k for k in indices
                  if 0 <= k < len(self.images) and self.images[k] is not None][:self.depth]
        for k in [k for k in self._pending if k not in wanted]:
            self._pending.pop(k).cancel()
        for k in wanted:
            if k not in self._pending:
                self._pending[k] = self.pool.submit(_acquire_in_worker, k, self.camera,
                                                    self.runway, self.config, self.prior)

    def take(self, index: int) -> Detection | None:
        """Frame ``index``'s detection from its worker (None: none ran ahead for it)."""
        future = self._pending.pop(index, None)
        return None if future is None else future.result()

    def close(self) -> None:
        for future in self._pending.values():
            future.cancel()
        self._pending.clear()

    def __enter__(self) -> AcquisitionsAhead:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _acquire_in_worker(index: int, camera, runway: Runway, config: DetectorConfig,
                       prior: ApproachPrior | None) -> Detection:
    """:func:`vision.detect.acquire` on frame ``index`` of the images the worker kept."""
    return acquire(_WORKER_IMAGES[index].gray(), camera, runway, config, prior)


def detect_frames(log: LogData, runway: Runway, config: DetectorConfig,
                  progress: Progress | None = None, track_back: bool = False,
                  rotations: CameraRotations | None = None,
                  prior: ApproachPrior | None = None, every: int = 1,
                  track_every: int | None = None, workers: Workers | None = None) -> FrameLines:
    """The first pass over the log's frames (:func:`first_pass_lines`), in this process: each
    frame's search starts from the frames before it, so the pass runs in order (split over
    processes, each share acquired afresh, and a share's first lock, 2.1-2.4 km out on the
    default log, was once a false runway); its decoding runs on a second thread, and with
    ``workers`` (holding the log's images) its next tries are acquired ahead in them."""
    started = time.perf_counter()
    results = first_pass_lines(log.images, log.frame_stamps, log.camera, runway, config,
                               track_back, progress, rotations, prior, every, track_every,
                               workers)
    return FrameLines([r[0] for r in results], [r[1] for r in results],
                      np.array([r[2] for r in results]), "detect", time.perf_counter() - started)


# -- the run -------------------------------------------------------------------------------------

@dataclass
class ProcessResult:
    log: LogData
    runway: Runway
    rig: CameraRig | None
    frames: FrameLines
    result: FilterResult | None  # None: the INS alone (no lines)
    free_ins: StateHistory | None
    timings: dict[str, float]
    warnings: list[str]


def process_log(path: str | Path, config: ProcessConfig, jobs: int = 1,
                show_progress: bool = False) -> ProcessResult:
    """One log end to end (see the module docstring), detection's guided searches in ``jobs``
    processes (a first pass runs in order in this one, its next acquisitions run ahead in them:
    :class:`AcquisitionsAhead`); ``show_progress`` draws the detection's progress bar on
    stderr."""
    t0 = time.perf_counter()
    runway = config.runway.build()
    log = load_log(path, config.topics.as_request())
    timings = {"read_s": time.perf_counter() - t0}
    notes = list(log.warnings) + list(log.report.warnings)
    progress = Progress(len(log.images), log.path.name) if show_progress else None
    mounting = camera_mounting(log, config)
    rig = None
    if log.camera is not None and mounting is not None:
        rig = CameraRig(log.camera, mounting[0], mounting[1])
    t_workers = time.perf_counter()
    with worker_pool(log.images, jobs if _detects(log, config) else 1, log.camera, runway,
                     config.detector) as workers:
        if workers is not None:  # detection's warm-up, then the forks
            timings["workers_s"] = time.perf_counter() - t_workers
        earth = earth_model(config.earth)
        searched_first = None
        if config.single_pass and rig is not None and _detects(log, config):
            from tools.single_pass import single_pass_lines  # it builds on this module

            frames, searched_first, lost = single_pass_lines(log, runway, config, rig, earth,
                                                             progress, workers)
            notes += lost
        else:
            frames = frame_lines(log, runway, config, progress,
                                 None if mounting is None else mounting[0], workers)
        if progress is not None:
            progress.update(progress.total)
        timings["detect_s"] = frames.detect_s
        result = free = None
        if rig is not None and any(line is not None for line in frames.lines):
            frames, result = _filtered(log, runway, config, rig, earth, frames, jobs, workers,
                                       timings, notes, searched_first)
        else:
            notes.append("no runway lines (or no camera model / mounting): nothing to filter; "
                         "the log's IMU is integrated alone from the truth's first pose"
                         if log.truth is not None else
                         "no runway lines (or no camera model / mounting): nothing to filter, "
                         "and no truth to start the INS from")
            free = _free_ins(log, earth)
    timings["total_s"] = time.perf_counter() - t0
    return ProcessResult(log, runway, rig, frames, result, free, timings, notes)


def _filtered(log: LogData, runway: Runway, config: ProcessConfig, rig: CameraRig,
              earth: EarthModel, frames: FrameLines, jobs: int, workers: Workers | None,
              timings: dict[str, float], notes: list[str],
              searched_first: NDArray[np.bool_] | None = None) -> tuple[FrameLines, FilterResult]:
    """The filter and its smoother on ``frames``; for detected lines with the guided pass, the
    frames detected again from the smoother's poses (:func:`guided_lines`, in ``jobs`` processes or
    ``workers``) and filtered again, the first pass's result kept if that fails: every frame
    after a first pass; after one pass guided by the running filter (:mod:`tools.single_pass`),
    those ``searched_first`` from images alone (the smoother's span holds those acquired again
    where the guide lost the runway). Returns the lines
    used and their result; ``timings`` and ``notes`` gain theirs."""
    t1 = time.perf_counter()
    result = run_filter(log.imu, log.frame_stamps, frames.lines, rig, runway, earth,
                        filter_config(config.filter, frames.source))
    timings["filter_s"] = time.perf_counter() - t1
    first = result
    one_pass = frames.source != "detect" and searched_first is not None
    again = config.guided_pass and (frames.source == "detect" or one_pass)
    if again and result.smoothed is not None:
        t2 = time.perf_counter()
        guided = guided_lines(log, runway, config.detector, rig, result.smoothed, frames, jobs,
                              workers, searched_first if one_pass else None)
        timings["detect_guided_s"] = time.perf_counter() - t2
        t3 = time.perf_counter()
        try:
            result = run_filter(log.imu, log.frame_stamps, guided.lines, rig, runway, earth,
                                filter_config(config.filter, guided.source))
            frames = guided
        except FusionError as exc:  # the second pass must never cost the first
            notes.append(f"the guided second detection pass is not used: {exc}")
        timings["filter_s"] += time.perf_counter() - t3
    notes += _restart_notes(first, log, config.filter,
                            "the " if result is first else "the first detection pass's ")
    if result is not first:
        notes += _restart_notes(result, log, config.filter, "the ")
    return frames, result


def _restart_notes(result: FilterResult, log: LogData, config: FilterConfig, which: str
                   ) -> list[str]:
    """A note of the filter's restarts (none: no note); ``which`` begins it ("the ")."""
    if not result.restarts:
        return []
    times = ", ".join(f"{t - log.frame_stamps[0]:.1f}" for t in result.restarts)
    return [f"{which}filter started again {len(result.restarts)} time(s), at {times} s into the "
            f"frames: every frame with lines was gated, or unusable at its state, for "
            f"{config.restart_after_s:g} s (its state and the frames disagreed: a false "
            f"detection before?); its result is the run the frames agree with most"]


def filter_config(config: FilterConfig, lines_from: str) -> FilterConfig:
    """The filter's configuration for lines from ``lines_from`` (:attr:`FrameLines.source`):
    detected lines' errors are correlated from frame to frame, and where the configuration does
    not say how (``line_bias_sigma`` unset) the detector's measured model is used
    (:data:`vision.detect.CORRELATED_ERRORS`, :mod:`fusion.line_bias`; every mode)."""
    if config.line_bias_sigma is not None or not lines_from.startswith("detect"):
        return config
    sigma, time_s = CORRELATED_ERRORS
    return config.replace(line_bias_sigma=sigma, line_bias_time_s=time_s)


def guided_chunk(images: list, stamps: NDArray, camera, runway: Runway, config: DetectorConfig,
                 rig: CameraRig, smoothed: StateHistory, decode_ahead: int | None = None
                 ) -> list[tuple[RunwayLines | None, str, float]]:
    """:class:`FilterGuidedDetector` over frames (a worker's share: each frame has its own
    prior, so any split gives the same lines), ``decode_ahead`` frames decoded ahead on a
    thread (None: :data:`DECODE_AHEAD`)."""
    detector = FilterGuidedDetector(camera, runway, config, rig, smoothed)
    depth = DECODE_AHEAD if decode_ahead is None else decode_ahead
    with DecodeAhead(images, depth) as frames:
        return [detector(frames.take(k), float(t)) for k, t in enumerate(stamps)]


#: forked workers get the log's images when the pool starts them (:func:`worker_pool`,
#: :func:`_take_images`), inheriting them from this process's memory, no copy made; off, or
#: where workers are not forked (the initializer's arguments would then be pickled whole to
#: each), the guided pass sends each its share with its task, pickled (the previous way), and
#: the first pass acquires in order here
INHERIT_IMAGES = True
#: with workers (``--jobs`` 2 or more, :func:`worker_pool`), the first pass's next
#: acquisitions run ahead in them (:class:`AcquisitionsAhead`); off, every try runs in order in
#: this process (the previous way)
ACQUIRE_AHEAD = True
#: the log's images in a worker (:func:`_take_images`)
_WORKER_IMAGES: list = []


@dataclass(frozen=True)
class Workers:
    """``jobs`` worker processes that hold the log's images (:func:`worker_pool`)."""

    pool: ProcessPoolExecutor
    jobs: int


@contextlib.contextmanager
def worker_pool(images: list, jobs: int, camera=None, runway: Runway | None = None,
                config: DetectorConfig | None = None) -> Iterator[Workers | None]:
    """``jobs`` worker processes holding ``images`` (:func:`_take_images`), for the first
    pass's acquisitions ahead and the guided pass; None with one job, or where the workers
    would not inherit the images (not forked, or :data:`INHERIT_IMAGES` off). They are forked
    here, before the first pass starts its decoding thread (a fork copies one thread only),
    and after detection's start-up cost is paid in this process with ``camera`` and ``runway``
    (:func:`vision.detect.warmup.warm_up`), so that they inherit it: forked cold, each paid
    0.46 s of it before its first acquisition, which the first pass waited for."""
    if jobs < 2 or not INHERIT_IMAGES or multiprocessing.get_start_method() != "fork":
        yield None
        return
    if camera is not None and runway is not None:
        warm_up(camera, runway, config)
    with ProcessPoolExecutor(max_workers=jobs, initializer=_take_images,
                             initargs=(images,)) as pool:
        pool.submit(int).result()  # under fork, the first task starts every worker
        yield Workers(pool, jobs)


def _take_images(images: list) -> None:
    """A worker's initializer (:func:`worker_pool`): keeps the log's ``images``, which a forked
    worker receives without a copy (the pool's ``initargs`` are not pickled under ``fork``)."""
    _WORKER_IMAGES[:] = images


def _worker_chunk(indices: NDArray, *args) -> list:
    """:func:`guided_chunk` over the frames ``indices`` of the images the worker kept."""
    return guided_chunk([_WORKER_IMAGES[k] for k in indices], *args)


def guided_lines(log: LogData, runway: Runway, config: DetectorConfig, rig: CameraRig,
                 smoothed: StateHistory, first: FrameLines, jobs: int = 1,
                 workers: Workers | None = None, only: NDArray[np.bool_] | None = None
                 ) -> FrameLines:
    """The second pass (:class:`FilterGuidedDetector`), in ``jobs`` processes (which decode
    each frame when they come to it: a decoding thread each would crowd the cores), else in
    this one, decoding ahead; a frame the first pass saw and this one does not keeps no lines
    (its first-pass lines had no better prior). Only the frames inside the smoother's span are
    searched, in equal shares (split over all frames, the worker with the approach's far half
    had nothing to do). ``workers`` holding the images (:func:`worker_pool`) take the shares by
    their indices, instead of 89 MB pickled through the pipes with the tasks (the default log's
    600 frames); without them, ``jobs`` workers are started here and sent the shares.
    ``only``: only these frames are searched again, the others keep ``first``'s lines (those
    a one-pass detection searched from the running filter, :mod:`tools.single_pass`)."""
    n = len(log.images)
    detector = FilterGuidedDetector(log.camera, runway, config, rig, smoothed)
    redo = np.ones(n, bool) if only is None else only
    work = np.flatnonzero([redo[k] and image is not None and detector.covers(float(t))
                           for k, (image, t) in enumerate(zip(log.images, log.frame_stamps,
                                                              strict=True))])
    out: list = [None] * n
    for k in np.flatnonzero(~redo):
        out[k] = (first.lines[k], first.reasons[k], float(first.quality[k]))
    shares = np.array_split(work, jobs) if jobs > 1 and len(work) >= 2 * jobs else [work]
    if len(shares) > 1:
        with contextlib.ExitStack() as stack:
            if workers is not None:
                pool, chunk, firsts = workers.pool, _worker_chunk, shares
            else:
                pool = stack.enter_context(ProcessPoolExecutor(max_workers=jobs))
                chunk, firsts = guided_chunk, [[log.images[k] for k in s] for s in shares]
            futures = [pool.submit(chunk, first, log.frame_stamps[share], log.camera, runway,
                                   config, rig, smoothed, 0)
                       for first, share in zip(firsts, shares, strict=True)]
            results = [f.result() for f in futures]
    else:
        results = [guided_chunk([log.images[k] for k in work], log.frame_stamps[work],
                                log.camera, runway, config, rig, smoothed)]
    for share, lines in zip(shares, results, strict=True):
        for k, result in zip(share, lines, strict=True):
            out[k] = result
    for k in range(n):
        if out[k] is None:
            out[k] = detector(log.images[k], float(log.frame_stamps[k]))
    source = "detect (guided by the first pass's smoother)" if only is None else first.source
    return FrameLines([o[0] for o in out], [o[1] for o in out], np.array([o[2] for o in out]),
                      source, first.detect_s)


def camera_mounting(log: LogData, config: ProcessConfig) -> tuple[NDArray, NDArray] | None:
    """``(C_b^c, lever arm)`` of the camera on the IMU: the config's, else the log's
    ``/tf_static`` (None: neither says)."""
    return config.mounting.matrices() or log.mounting


def camera_rotations(log: LogData, R_cb: NDArray | None) -> CameraRotations | None:
    """The camera's rotations between frames from the log's gyro through the mounting
    ``R_cb`` (None without a mounting or with too few samples: the first pass then follows
    the frames' poses alone)."""
    if R_cb is None or log.imu is None or len(log.imu.t) < 2:
        return None
    return CameraRotations(log.imu.t, log.imu.gyro, R_cb)


def frame_lines(log: LogData, runway: Runway, config: ProcessConfig,
                progress: Progress | None = None, R_cb: NDArray | None = None,
                workers: Workers | None = None) -> FrameLines:
    """The frames' lines, the first pass's where detected: the log's, or detected (gyro-aided
    through the mounting ``R_cb``, acquiring ahead in ``workers`` where
    :data:`ACQUIRE_AHEAD`)."""
    if _uses_log_lines(log, config):
        if log.log_lines is None:
            raise LogError(f"{log.path}: lines = 'log' but the log has no RunwayLines topic")
        reasons = ["found" if x is not None else "not in the log" for x in log.log_lines]
        return FrameLines(log.log_lines, reasons, np.ones(len(reasons)), "log")
    if not any(i is not None for i in log.images):
        return FrameLines([None] * len(log.images), ["no image"] * len(log.images),
                          np.zeros(len(log.images)), "detect")
    if log.camera is None:
        raise LogError(f"{log.path}: images but no CameraInfo: the detector needs the camera model")
    rotations = camera_rotations(log, R_cb)
    return detect_frames(log, runway, config.detector, progress, config.track_back, rotations,
                         config.approach_prior, *first_pass_rates(config, rotations is not None),
                         workers=workers if ACQUIRE_AHEAD else None)


def _uses_log_lines(log: LogData, config: ProcessConfig) -> bool:
    return config.lines == "log" or (config.lines == "auto" and log.log_lines is not None)


def _detects(log: LogData, config: ProcessConfig) -> bool:
    """Whether :func:`frame_lines` detects the lines in the log's images."""
    return (not _uses_log_lines(log, config) and log.camera is not None
            and any(i is not None for i in log.images))


def first_pass_rates(config: ProcessConfig, gyro_aided: bool) -> tuple[int, int]:
    """Every how-many-th frame the first pass looks at while it acquires and while it tracks:
    every frame without a guided pass; :attr:`ProcessConfig.first_pass_track_every` only when
    the track is ``gyro_aided``. Without the gyro its constant-rate model does not predict
    0.2 s ahead through the weave: 4 frames apart it lost the runway after 3 tracked frames
    (the gyro-aided track, 8 frames apart, held it; ``tests/test_process.py::
    test_a_sparse_first_pass_keeps_its_lock_through_the_weave``'s frames, a one-off run)."""
    if not config.guided_pass:
        return 1, 1
    every = config.first_pass_every
    return every, config.first_pass_track_every if gyro_aided else every


def earth_model(cfg: EarthConfig) -> EarthModel:
    return EarthModel(cfg.latitude_deg, cfg.height_m, cfg.runway_heading_deg, cfg.earth_rotation,
                      cfg.spherical)


def _free_ins(log: LogData, earth: EarthModel) -> StateHistory | None:
    if log.truth is None:
        return None
    start = log.truth.state(0)
    i0 = int(np.searchsorted(log.imu.t, log.truth.t[0]))
    imu = log.imu
    track = Strapdown(earth).integrate(start, type(imu)(imu.t[i0:], imu.gyro[i0:], imu.accel[i0:]))
    n = len(track.t)
    return StateHistory(track.t, track.position_w, track.velocity_w, track.quaternion,
                        np.zeros((n, 3)), np.zeros((n, 3)), np.full((n, 15), np.nan))


# -- outputs -------------------------------------------------------------------------------------

def write_outputs(res: ProcessResult, out: Path) -> dict:
    """Every output of one log into ``out`` (see the module docstring); the summary's
    ``timings_s.outputs_s`` is the time they took, the plots drawn meanwhile."""
    from tools.plots import BackgroundPlots

    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    plots = BackgroundPlots(res, out)
    try:
        summary = _summary(res)
        _write_trajectories(res, out)
        _write_mcap(out / "result.mcap", res)
    except BaseException:
        plots.cancel()
        raise
    summary["plots"] = plots.result()
    summary["timings_s"]["outputs_s"] = time.perf_counter() - started
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))
    return summary


def _write_trajectories(res: ProcessResult, out: Path) -> None:
    """``trajectory.tum`` (the smoother's, else the filter's, else the INS alone's),
    ``trajectory_filter.tum`` and ``estimates.csv``."""
    fr = res.result
    if fr is not None:
        final = fr.smoothed if fr.smoothed is not None else fr.epochs
        write_tum(out / "trajectory.tum", final.t, final.position_w, final.quaternion)
        write_tum(out / "trajectory_filter.tum", fr.filtered.t, fr.filtered.position_w,
                  fr.filtered.quaternion)
        _write_csv(out / "estimates.csv", fr)
    elif res.free_ins is not None:
        write_tum(out / "trajectory.tum", res.free_ins.t, res.free_ins.position_w,
                  res.free_ins.quaternion)


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.floating | np.integer):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")


def _summary(res: ProcessResult) -> dict:
    log = res.log
    reasons = Counter(res.frames.reasons)
    streams = {topic: {"messages": s.count, "unset_stamps": s.unset_stamps,
                       "dropped_nonfinite": s.dropped_nonfinite,
                       "dropped_backwards": s.dropped_backwards,
                       "dropped_duplicate": s.dropped_duplicate, "dropped_stray": s.dropped_stray,
                       "dropped_late": s.dropped_late, "decode_errors": s.decode_errors,
                       "lost_to_damage": log.report.lost.get(topic, 0), "gaps": s.gaps,
                       "max_gap_s": s.max_gap,
                       "jitter_s": s.jitter if math.isfinite(s.jitter) else None}
               for topic, s in log.report.streams.items()}
    out = {
        "log": str(log.path), "complete": log.report.complete,
        "topics": log.selection, "duration_s": log.duration_s,
        "imu_samples": len(log.imu) if log.imu is not None else 0,
        "frames": len(log.frame_stamps), "lines_from": res.frames.source,
        "frames_with_lines": int(sum(x is not None for x in res.frames.lines)),
        "detection": dict(reasons), "streams": streams, "warnings": res.warnings,
        "timings_s": dict(res.timings),
    }
    fr = res.result
    if fr is not None:
        out["updates"] = fr.updates.counts()
        out["rejected_updates"] = fr.updates.reasons()
        out["covariance_repairs"] = fr.covariance_repairs
        # the frames' exposure times (log clock) the filter started again from
        out["filter_restarts_s"] = fr.restarts
        if fr.epochs.time_offset is not None and len(fr.epochs):
            # beyond the configured latency: the frames' exposure is stamp - latency + offset
            out["camera_time_offset_s"] = {"value": float(fr.epochs.time_offset[-1]),
                                           "sigma": float(fr.epochs.std[-1, -1])}
        out["timings_s"] = {**res.timings, **{f"filter.{k}": v for k, v in fr.timings.items()}}
        if log.truth is not None:
            out["truth"] = _truth_metrics(fr, log)
    return out


def _truth_metrics(fr: FilterResult, log: LogData) -> dict:
    t_end = min(log.truth.t[-1], fr.epochs.t[-1])
    last30 = (t_end - 30.0, t_end)
    out = {}
    for name, history in (("filter", fr.epochs), ("smoother", fr.smoothed)):
        if history is None:
            continue
        inside = (history.t >= log.truth.t[0]) & (history.t <= log.truth.t[-1])
        if inside.sum() < 2:
            continue
        h = history_subset(history, inside)
        whole = summarize(h, log.truth, fr.updates)
        tail = summarize(h, log.truth, window=last30)
        out[name] = {"rmse_position_m": whole.rmse_position,
                     "rmse_position_last_30s_m (cross, along, height)": tail.rmse_position,
                     "rmse_velocity_mps": whole.rmse_velocity,
                     "rmse_attitude_rad": whole.rmse_attitude,
                     "nees_position": whole.nees_position, "nees_velocity": whole.nees_velocity,
                     "nees_attitude": whole.nees_attitude}
        if name == "filter":
            out[name]["nis_mean"] = whole.nis
            out[name]["nis_dof_mean"] = whole.nis_dof
    return out


def history_subset(h: StateHistory, keep: NDArray) -> StateHistory:
    return StateHistory(h.t[keep], h.position_w[keep], h.velocity_w[keep], h.quaternion[keep],
                        h.accel_bias[keep], h.gyro_bias[keep], h.std[keep],
                        None if h.covariance is None else h.covariance[keep])


def _write_csv(path: Path, fr: FilterResult) -> None:
    from data.atomic import atomic_text

    cols = ["t", "x", "y", "z", "vx", "vy", "vz", "roll_deg", "pitch_deg", "yaw_deg",
            "sx", "sy", "sz", "svx", "svy", "svz", "sroll_deg", "spitch_deg", "syaw_deg"]
    with atomic_text(path) as fh:
        w = csv.writer(fh)
        w.writerow(["kind", *cols])
        for kind, h in (("filter", fr.epochs), ("smoother", fr.smoothed)):
            if h is None:
                continue
            ypr = h.rotation.as_euler("ZYX", degrees=True)
            for i in range(len(h)):
                s = h.std[i]
                w.writerow([kind, f"{h.t[i]:.6f}", *(f"{v:.4f}" for v in h.position_w[i]),
                            *(f"{v:.4f}" for v in h.velocity_w[i]),
                            f"{ypr[i, 2]:.4f}", f"{ypr[i, 1]:.4f}", f"{ypr[i, 0]:.4f}",
                            *(f"{v:.4f}" for v in s[0:3]), *(f"{v:.4f}" for v in s[3:6]),
                            *(f"{math.degrees(v):.5f}" for v in s[6:9])])


def _write_mcap(path: Path, res: ProcessResult) -> None:
    fr = res.result
    with LogWriter(path) as log:
        if fr is not None:
            for topic, h in (("/runway_nav/filter/pose", fr.epochs),
                             ("/runway_nav/smoother/pose", fr.smoothed)):
                if h is None:
                    continue
                for i in range(len(h)):
                    cov = None if h.covariance is None else _pose_cov(h.covariance[i])
                    log.pose_with_covariance(topic, h.t[i], RUNWAY_FRAME, h.position_w[i],
                                             h.quaternion[i], cov)
            for i, t in enumerate(fr.updates.time):
                innovation = fr.updates.innovation[i]
                log.filter_diagnostics("/runway_nav/filter/diagnostics", float(t),
                                       fr.updates.kind[i], innovation, np.zeros(len(innovation)),
                                       float(np.nan_to_num(fr.updates.nis[i])),
                                       fr.updates.status[i] == "accepted", fr.updates.reason[i])
            if res.rig is not None:
                fixes = vision_fixes(res.log.frame_stamps, res.frames.lines, res.rig, res.runway)
                ros = [3, 4, 5, 0, 1, 2]  # [δθ, δp] -> ROS (x, y, z, rx, ry, rz)
                for i, t in enumerate(fixes.times):
                    log.pose_with_covariance("/runway_nav/vision/pose", t, RUNWAY_FRAME,
                                             fixes.position_w[i], fixes.quaternion[i],
                                             fixes.covariance[i][np.ix_(ros, ros)])
        elif res.free_ins is not None:
            h = res.free_ins
            for i in range(0, len(h), 10):
                log.pose_with_covariance("/runway_nav/ins/pose", h.t[i], RUNWAY_FRAME,
                                         h.position_w[i], h.quaternion[i], None)
        if res.log.camera is not None:
            for t, lines in zip(res.log.frame_stamps, res.frames.lines, strict=True):
                if lines is not None:
                    log.line_annotations("/runway_nav/lines/annotations", float(t),
                                         _segments(lines, res.log.camera))


def _pose_cov(P: NDArray) -> NDArray:
    """ROS pose covariance (x, y, z, rx, ry, rz) from the filter's 15x15 [δp, δv, δθ, ...]."""
    idx = [0, 1, 2, 6, 7, 8]
    return P[np.ix_(idx, idx)]


def _segments(lines: RunwayLines, camera) -> list:
    """The detected triangle (and far end) as raw-pixel segments between their intersections."""
    def meet(a, b):
        h = a.intersect(b)
        return None if abs(h[2]) < 1e-12 else h[:2] / h[2]

    # without a threshold (out of view) the edges start at the bottom of the image
    near = lines.threshold if lines.threshold is not None else ImageLine(
        np.array([0.0, 1.0, -(camera.height - 1.0)]))
    tl, tr = meet(lines.left, near), meet(lines.right, near)
    vp = meet(lines.left, lines.right)
    if tl is None or tr is None:
        return []
    far_l = vp if lines.far_end is None or meet(lines.left, lines.far_end) is None else \
        meet(lines.left, lines.far_end)
    far_r = vp if lines.far_end is None or meet(lines.right, lines.far_end) is None else \
        meet(lines.right, lines.far_end)
    segs = [(tl, tr)] if lines.threshold is not None else []
    for a, b in ((tl, far_l), (tr, far_r)):
        if b is not None:
            segs.append((a, a + 0.9 * (b - a)))
    out = []
    for a, b in segs:
        pts = distort_ideal(camera, np.linspace(a, b, 12))
        out += [(pts[i], pts[i + 1]) for i in range(len(pts) - 1)]
    return out


# -- many logs -----------------------------------------------------------------------------------

class Progress:
    """``frames/s`` and an ETA on one line of stderr."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label = max(total, 1), label
        self.start = time.perf_counter()
        self._last = 0.0

    def update(self, done: int) -> None:
        now = time.perf_counter()
        if now - self._last < 0.25 and done < self.total:
            return
        self._last = now
        rate = done / max(now - self.start, 1e-9)
        eta = (self.total - done) / rate if rate > 0 else math.inf
        bar = "#" * int(30 * done / self.total)
        eta_text = f"{eta:5.0f} s" if math.isfinite(eta) else "    ?"
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {done}/{self.total} frames "
                         f"{rate:6.1f}/s ETA {eta_text}")
        if done >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _one(path: str, config: ProcessConfig, out: Path, jobs: int, quiet: bool) -> dict:
    return write_outputs(process_log(path, config, jobs, show_progress=not quiet), out)


#: why a log of :func:`process_many` has no output when its pool broke
BROKEN_POOL = ("a worker process ended abruptly (out of memory, or killed) before this log "
               "was done: no output; process it again, with fewer --jobs")


def _worker(args) -> tuple[str, dict | None, str | None]:
    path, config, out = args
    try:
        return path, _one(path, config, out, 1, True), None
    except (LogError, FusionError, VisionError, ConfigError, OSError) as exc:
        return path, None, f"{type(exc).__name__}: {exc}"


def process_many(paths: list[str], config: ProcessConfig, out: Path, jobs: int = 1,
                 quiet: bool = False) -> tuple[list[dict], list[str]]:
    """Each log into ``out/<log name>/``; several logs in parallel processes (one each), one
    log with its guided detection pass spread over ``jobs`` processes. Returns the summaries
    and the failures (one line each); a combined ``summary.csv`` goes into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    folders = _folders(paths, out)
    summaries, failures = [], []
    if len(paths) == 1:
        summaries.append(_one(paths[0], config, folders[0], jobs, quiet))
    else:
        with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
            futures = [pool.submit(_worker, (p, config, f))
                       for p, f in zip(paths, folders, strict=True)]
            for path, future in zip(paths, futures, strict=True):
                try:
                    _, summary, error = future.result()
                except BrokenProcessPool:  # every log not yet done when a worker died
                    summary, error = None, BROKEN_POOL
                if error:
                    failures.append(f"{path}: {error}")
                else:
                    summaries.append(summary)
                    if not quiet:
                        print(f"{path}: done", file=sys.stderr)
    _combined_table(summaries, out / "summary.csv")
    return summaries, failures


def _folders(paths: list[str], out: Path) -> list[Path]:
    names: Counter[str] = Counter()
    folders = []
    for p in paths:
        stem = Path(p).stem or Path(p).name
        names[stem] += 1
        folders.append(out / (stem if names[stem] == 1 else f"{stem}-{names[stem]}"))
    return folders if len(paths) > 1 else [out]


def _combined_table(summaries: list[dict], path: Path) -> None:
    from data.atomic import atomic_text

    with atomic_text(path) as fh:
        w = csv.writer(fh)
        w.writerow(["log", "duration_s", "frames", "frames_with_lines", "accepted_updates",
                    "gated_updates", "rmse_cross_m", "rmse_along_m", "rmse_height_m",
                    "nees_position", "total_s"])
        for s in summaries:
            ups = s.get("updates", {})
            acc = sum(v.get("accepted", 0) for v in ups.values())
            gated = sum(v.get("gated", 0) for v in ups.values())
            tm = s.get("truth", {}).get("smoother") or s.get("truth", {}).get("filter") or {}
            rmse = tm.get("rmse_position_m", [math.nan] * 3)
            w.writerow([s["log"], f"{s['duration_s']:.1f}", s["frames"], s["frames_with_lines"],
                        acc, gated, *(f"{v:.3f}" for v in rmse),
                        f"{tm.get('nees_position', math.nan):.2f}", f"{s['timings_s']['total_s']:.1f}"])
