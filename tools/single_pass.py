"""One detection pass over a log, each frame searched where the running filter predicts the runway.

``runway-nav process`` detects a log's frames twice by default: a first pass from images alone
(:class:`tools.process.FrameDetector`: acquisition, then a pose track of the frames' own poses),
filtered and smoothed, then every frame again from the smoother's pose
(:func:`tools.process.guided_lines`). With :attr:`tools.process.ProcessConfig.single_pass` the
frames are searched once, in order, as issue 10 describes: the first pass runs only until its
lock's lines start the filter (:class:`FilterStart`, the vision start of
:func:`fusion.initialisation.initialise_from_lines`); from there each frame is tracked from the
pose that :class:`fusion.guiding.GuidingFilter` predicts for it, having absorbed the lines of the
frames up to :data:`LAG` before it. So up to LAG frames are in the workers at once (decoded
and tracked there, :func:`tools.process.worker_pool`) while the filter runs in order here, and
the lines do not depend on the number of workers. Where the guide loses the runway, the frames from there
are acquired again from images alone; those that lie in the smoother's span are then searched
again from the smoother's poses, as the two-pass design searches all of them
(:func:`tools.process.process_log`, with ``guided_pass``).
"""

from __future__ import annotations

import time
from collections import deque
from concurrent.futures import Future

import numpy as np
from numpy.typing import NDArray

from data.prefetch import DecodeAhead
from fusion.config import FilterConfig
from fusion.earth import EarthModel
from fusion.errors import FusionError
from fusion.guiding import GuidingFilter
from fusion.initialisation import Initialisation, initialise_from_lines
from fusion.measurements import CameraRig
from tools import process
from tools.logdata import LogData
from vision.detect import DetectorConfig, LineTracker
from vision.lines import RunwayLines
from vision.runway import Runway

#: frame ``k`` is searched from the guiding filter having absorbed the frames up to ``k - LAG``
#: (the state propagated over the rest by the IMU, 0.15 s at 20 Hz): frames ``k - 2`` to ``k``
#: in the workers at once, whatever the number of workers
LAG = 3

#: the source of the lines in :class:`tools.process.FrameLines`
SOURCE = "detect (one pass, guided by the running filter)"

Result = tuple[RunwayLines | None, str, float]


class FilterStart:
    """Asked after each frame of a first pass from frame ``begin`` on
    (:func:`tools.process.first_pass_lines`'s ``stop``): whether its lines so far start the
    filter (the vision start over ``init_window_s``), kept in :attr:`initial`."""

    def __init__(self, log: LogData, rig: CameraRig, runway: Runway, earth: EarthModel,
                 config: FilterConfig, begin: int = 0) -> None:
        self.log, self.rig, self.runway, self.earth, self.config = log, rig, runway, earth, config
        self.begin = begin
        self.exposure = log.frame_stamps - config.latency_s
        self.initial: Initialisation | None = None
        self._since: float | None = None  # the exposure of the first frame with lines

    def __call__(self, k: int, results: list[Result]) -> bool:
        if results[-1][0] is None:
            return False
        if self._since is None:
            self._since = float(self.exposure[k])
        if self.exposure[k] - self._since < self.config.init_window_s:
            return False
        n = len(self.exposure)
        lines = ([None] * self.begin + [r[0] for r in results]
                 + [None] * (n - self.begin - len(results)))
        c = self.config
        try:
            self.initial = initialise_from_lines(self.exposure, lines, self.log.imu, self.rig,
                                                 self.runway, self.earth, c.noise(),
                                                 c.init_window_s, c.init_covariance_scale,
                                                 c.init_inflate_by_scatter)
        except FusionError:
            return False
        return True


class GuidedSearch:
    """Frames tracked from given priors: in the workers holding the log's images (each decodes
    its frame), else here, decoded ahead on a thread; each search's result a future."""

    def __init__(self, log: LogData, runway: Runway, config: DetectorConfig,
                 workers: process.Workers | None) -> None:
        self.log, self.runway, self.config, self.workers = log, runway, config, workers
        self.tracker = LineTracker(log.camera, runway, config)
        self.frames = (DecodeAhead(log.images, process.DECODE_AHEAD) if workers is None
                       else None)

    def submit(self, k: int, prior: tuple[NDArray, NDArray, NDArray]) -> Future:
        if self.workers is not None:
            return self.workers.pool.submit(_search_in_worker, k, self.log.camera, self.runway,
                                            self.config, prior)
        done: Future = Future()
        done.set_result(process.track_frame(self.tracker, self.frames.take(k), prior))
        return done

    def close(self) -> None:
        if self.frames is not None:
            self.frames.close()


def _search_in_worker(k: int, camera, runway: Runway, config: DetectorConfig, prior) -> Result:
    """:func:`tools.process.track_frame` on frame ``k`` of the images the worker kept."""
    return process.track_frame(LineTracker(camera, runway, config), process._WORKER_IMAGES[k],
                               prior)


def single_pass_lines(log: LogData, runway: Runway, config: process.ProcessConfig,
                      rig: CameraRig, earth: EarthModel,
                      progress: process.Progress | None = None,
                      workers: process.Workers | None = None
                      ) -> tuple[process.FrameLines, NDArray[np.bool_], list[str]]:
    """The frames' lines from one pass (module docstring); which frames a first pass searched
    (before the filter started, or after the guided search lost the runway: see
    :class:`_GuidedPass`), and a note for each time the runway was acquired again. Where the
    filter never starts, the lines are the first pass's over every frame, as
    :func:`tools.process.frame_lines` gives them (source "detect")."""
    started = time.perf_counter()
    fconfig = process.filter_config(config.filter, "detect")
    rotations = process.camera_rotations(log, rig.R_cb)
    every, track_every = process.first_pass_rates(config, rotations is not None)
    n = len(log.images)
    out: list[Result | None] = [None] * n
    searched_first = np.zeros(n, bool)
    notes: list[str] = []
    begin, guided = 0, False
    while begin < n:
        start = FilterStart(log, rig, runway, earth, fconfig, begin)
        first = process.first_pass_lines(
            log.images, log.frame_stamps, log.camera, runway, config.detector, False, progress,
            rotations, config.approach_prior, every, track_every,
            workers if process.ACQUIRE_AHEAD else None, stop=start, begin=begin)
        end = begin + len(first)
        out[begin:end] = first
        searched_first[begin:end] = True
        if start.initial is None:
            break
        guided = True
        guide = GuidingFilter(log.imu, start.exposure, rig, runway, earth, fconfig,
                              start.initial)
        for k in range(begin, end):
            if guide.covers(k):
                guide.absorb(k, out[k][0])
        pass_ = _GuidedPass(log, runway, config.detector, rig, guide, out, workers,
                            fconfig.restart_after_s)
        lost = pass_.run(end, progress)
        if lost is None:
            break
        notes.append(f"the guided search lost the runway at {pass_.lost_at:.1f} s into the "
                     f"frames (no update accepted for {fconfig.restart_after_s:g} s): "
                     f"acquired again from there")
        begin = lost
    for k in range(n):
        if out[k] is None:
            out[k] = (None, "no image" if log.images[k] is None
                      else "outside the guiding filter's span", 0.0)
    lines = process.FrameLines([o[0] for o in out], [o[1] for o in out],
                               np.array([o[2] for o in out]),
                               SOURCE if guided else "detect", time.perf_counter() - started)
    return lines, searched_first, notes


class _GuidedPass:
    """Frames searched from the guide's prediction, the guide absorbing each frame's lines in
    order (:data:`LAG` frames behind the search); ``out`` filled in. Where the guide accepts no
    frame's lines for ``lost_after_s`` (its start was on a false runway, or it drifted off
    the true one), the search stops: the frames from there are acquired again
    (:func:`single_pass_lines`)."""

    def __init__(self, log: LogData, runway: Runway, config: DetectorConfig, rig: CameraRig,
                 guide: GuidingFilter, out: list, workers: process.Workers | None,
                 lost_after_s: float) -> None:
        self.log, self.rig, self.guide, self.out = log, rig, guide, out
        self.lost_after_s = lost_after_s
        self.search = GuidedSearch(log, runway, config, workers)
        self.pending: deque[tuple[int, Future]] = deque()
        self.last = -1  # the last frame submitted
        self._accepted_t: float | None = None  # the exposure of the last accepted frame
        self.lost_at = float("nan")  # s into the frames

    def run(self, begin: int, progress: process.Progress | None = None) -> int | None:
        """Frames ``begin`` on, those the guide covers that have an image; returns the frame
        to acquire again from where the guide lost the runway (None: it kept it)."""
        try:
            for k in range(begin, len(self.log.images)):
                if self.log.images[k] is None or not self.guide.covers(k):
                    continue
                while self.pending and self.pending[0][0] <= k - LAG:
                    if self._absorb_next():
                        return self._stop()
                x, P = self.guide.prior(k)
                prior = process.camera_prior(self.rig, x[6:10], x[0:3], P)
                self.pending.append((k, self.search.submit(k, prior)))
                self.last = k
                if progress:
                    progress.update(k + 1)
            while self.pending:
                if self._absorb_next():
                    return self._stop()
            return None
        finally:
            for _, future in self.pending:
                future.cancel()
            self.search.close()

    def _absorb_next(self) -> bool:
        """The oldest search's lines absorbed; whether the guide has lost the runway."""
        k, future = self.pending.popleft()
        self.out[k] = future.result()
        t = float(self.guide.exposure[k])
        if self._accepted_t is None:
            self._accepted_t = t  # the guide starts from accepted lines
        if self.guide.absorb(k, self.out[k][0]) == "accepted":
            self._accepted_t = t
        elif t - self._accepted_t > self.lost_after_s:
            self.lost_at = t - float(self.guide.exposure[0])
            return True
        return False

    def _stop(self) -> int:
        """The frames still searched kept as they come; the frame after the last submitted."""
        while self.pending:
            k, future = self.pending.popleft()
            self.out[k] = future.result()
        return self.last + 1
