"""Runway lines in camera images: tracking with a predicted pose, acquisition without one.

Both end in the same measurement (:class:`LineTracker`): along each predicted line, grey-level
profiles are sampled across it in the *undistorted* image (through :class:`vision.camera.Camera`,
so lens distortion never bends a line); on each profile the edge is the outermost significant
peak of the derivative-of-Gaussian response, located to sub-pixel by a parabola; one polarity is
kept per line (the majority), RANSAC rejects markings and clutter, and a total-least-squares fit
of the inliers gives the line with its covariance.

* Edges: the outermost peak is the boundary of the paved runway, not the inner side of an edge
  stripe, 0.9 m inside it.
* Threshold: searched across the runway between the edges; the outermost peak toward the approach
  is the start of the threshold markings where there are markings (a stopway's far end has the
  other polarity and falls out with the polarity vote), else the end of the pavement.
* Covariance: the line's error in this frame (``ImageLine.cov``), from the inliers' robust
  spread (inflated for the correlation of neighbouring profiles: the image blur spans several
  samples) and a model of the errors the points share (edge location, a fading line's pull
  toward its neighbours), fitted to rendered truth (:func:`frame_error_variances`,
  ``python -m tools.line_calibration``); and the covariance a filter taking frames as
  independent uses (``ImageLine.filter_cov``: the scatter floored for the sub-pixel bias of edge
  location, which the frames around it repeat). ``docs/BENCHMARKS.md`` checks both.

Acquisition (:func:`acquire`) finds line segments (bright thin lines through a top-hat and the
probabilistic Hough transform by default, a frame with few of them and no runway searched again
at lower levels for a conclusive runway, the last smoothed along the image columns, the way far
edges run; Canny + Hough and OpenCV's LSD are options, measured
beside it in ``tools/bench_detect.py``), forms edge-pair hypotheses that converge to a vanishing
point above them, puts the threshold across their lower ends, solves the pose in closed form
(:func:`vision.pose.solve_pose_batch`) and rejects poses outside the approach envelope. It ranks
the survivors by how much they look like a runway before tracking any (a centreline between the
edges, two edges alike, no threshold bars beyond them), tracks the first few with a prior stated
in the image (:func:`hypothesis_covariance`: the lines where their segments are, the threshold's
tilt free), and scores those by their lines' support, contrast and the runway's markings: what
separates the runway from a taxiway, a road or a field boundary.

Without an inertial filter (a log's first detection pass), tracking starts from the prediction
of :class:`PoseTrack` (:mod:`vision.detect.motion`), a constant-velocity filter on the frames'
single-frame poses.

Pose convention: ``R_cw = C_w^c``, ``position_w`` the camera centre in ``w``; a pose covariance
is 6x6 over ``[δθ_w, δp_w]`` (:mod:`vision.uncertainty`).
"""

from vision.detect.acquisition import (
    MAX_SEGMENTS,
    REFUTED,
    RIDGE_LEVELS,
    RIDGE_MIN_SEGMENTS,
    ApproachPrior,
    Hypotheses,
    PreparedFrame,
    Segment,
    Verdict,
    acquire,
    find_segments,
    hypothesis_covariance,
    hypothesis_tracker,
    judge_hypothesis,
    prepare_frame,
    rank_hypotheses,
    searches_next_level,
    tracked_hypotheses,
)
from vision.detect.detection import (
    CORRELATED_ERRORS,
    INCONSISTENT,
    LINE_NAMES,
    LOW_CONTRAST,
    OUT_OF_VIEW,
    TOO_SMALL,
    UNLIKE_ANNEX_14,
    Detection,
    DetectorConfig,
    LineFit,
)
from vision.detect.motion import CameraRotations, MotionModel, PoseTrack
from vision.detect.tracker import (
    LineTracker,
    distort_ideal,
    frame_error_variances,
    predicted_corners,
    stripe_drifts,
)

__all__ = ["CORRELATED_ERRORS", "INCONSISTENT", "LINE_NAMES", "LOW_CONTRAST", "MAX_SEGMENTS",
           "OUT_OF_VIEW", "REFUTED", "RIDGE_LEVELS", "RIDGE_MIN_SEGMENTS", "TOO_SMALL",
           "UNLIKE_ANNEX_14", "ApproachPrior", "CameraRotations", "Detection", "DetectorConfig",
           "Hypotheses", "LineFit", "LineTracker", "MotionModel", "PoseTrack", "PreparedFrame",
           "Segment", "Verdict",
           "acquire", "distort_ideal", "find_segments", "frame_error_variances",
           "hypothesis_covariance", "hypothesis_tracker",
           "judge_hypothesis", "predicted_corners", "prepare_frame", "rank_hypotheses",
           "searches_next_level", "stripe_drifts", "tracked_hypotheses"]
