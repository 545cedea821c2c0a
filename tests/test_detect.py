"""Runway line detection on rendered frames, against the renderer's truth."""

import dataclasses

import cv2
import numpy as np
import pytest

from tools.sim.bars import bar_boundary_errors, edge_stripe_boundary_errors
from tools.sim.render import frame_truth
from tools.sim.scenario import RENDER_PRESETS, Scenario
from tools.sim.simulator import simulate
from vision.detect import (
    INCONSISTENT,
    LOW_CONTRAST,
    OUT_OF_VIEW,
    TOO_SMALL,
    UNLIKE_ANNEX_14,
    ApproachPrior,
    DetectorConfig,
    LineTracker,
    acquire,
    distort_ideal,
    find_segments,
    frame_error_variances,
    judge_hypothesis,
    predicted_corners,
    prepare_frame,
    stripe_drifts,
)
from vision.errors import InvalidInputError
from vision.lines import fit_line
from vision.uncertainty import apply_pose_error


def _corner_errors(lines, truth):
    """Distances (px) of the true threshold corners from each detected line."""
    c = truth.corners_ideal
    return np.concatenate([np.abs(lines.left.distance(c[[0]])), np.abs(lines.right.distance(c[[1]])),
                           np.abs(lines.threshold.distance(c[:2]))])


def _rendered_frame(seed: int, index: int, **changes):
    """Frame ``index`` of the default approach of ``seed`` with the scenario's ``changes``: the
    simulation, the frame's truth and its rendered image."""
    sim = simulate(Scenario(seed=seed).replace(**changes))
    f = sim.frames[index]
    return sim, frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w), sim.image(f)


@pytest.fixture(scope="module")
def approach():
    """640x360 frames from 1.5 km to 300 m, clear air, taxiway and road distractors."""
    return simulate(Scenario(seed=3).replace(camera={"width": 640, "height": 360},
                                             approach={"start_distance_m": 1500.0,
                                                       "end_distance_m": 300.0}))


def _prior(frame, rng, runway):
    """A filter-like prediction: the true pose moved by a draw from its covariance (0.3 mrad,
    0.3 m + 0.05 % of the range)."""
    distance = frame.position_w[1] - runway.half_length
    cov = np.diag([0.3e-3**2] * 3 + [(0.3 + 5e-4 * distance) ** 2] * 3)
    R, p = apply_pose_error(frame.R_cw, frame.position_w, rng.multivariate_normal(np.zeros(6), cov))
    return R, p, cov


def test_tracked_lines_against_rendered_truth(approach):
    """Every frame found; lines within 0.5 px of the true corners (median 0.2); offsets and
    angles normalized by their own covariance (the frame's) have a variance near 1 (not 10,
    not 0.1): 1.5 at this 640x360 camera (measured), 2.8 without the frame model's term for
    side stripes thinner than the noise resolves (``frame_thin_px``), which the edges of a
    low-resolution camera cross 1-2 km out (``python -m tools.line_calibration``); at
    1280x720 the next test holds it within 50 % of 1."""
    tracker = LineTracker(approach.camera, approach.runway)
    rng = np.random.default_rng(5)
    errors, z = [], []
    for f in approach.frames[::24]:
        truth = frame_truth(approach.camera, approach.runway, f.R_cw, f.position_w)
        R, p, cov = _prior(f, rng, approach.runway)
        det = tracker.track(approach.image(f), R, p, cov)
        assert det.found, det.reason
        assert 0.3 < det.quality <= 1.0
        errors.append(_corner_errors(det.lines, truth))
        for name, line in det.lines.items():
            point, s_angle, s_offset = line.local_uncertainty()
            true = getattr(truth.lines, name)
            z.append(true.distance(point[None])[0] / s_offset)
            z.append(((line.theta - true.theta + np.pi / 2) % np.pi - np.pi / 2) / s_angle)
    errors = np.concatenate(errors)
    # 0.13 and 0.62 px (0.68 with the inner flanks taken as the edge)
    assert np.median(errors) < 0.25 and np.percentile(errors, 95) < 0.7
    z = np.array(z)
    assert 0.5 < np.var(z) < 2.0, np.var(z)


def test_a_lines_stated_covariance_is_its_error_in_the_frame():
    """At 1280x720, over a clear approach from 2.6 km to 300 m of a seed the frame model was
    not fitted on (seed 4; fitted on 0-1 at 1280x720 and 640x360), the offsets' and angles'
    errors normalized by the lines' own covariance have variances 1.08 and 1.14 (measured),
    none beyond 5 (3.5). With the filter's covariance instead (the floors: cautious in clear
    air) 0.07 and 0.21; with the points' scatter alone the offsets' is 6.4. Broken, the model
    fails it: without its constant offset and tilt 60 and 2.7, with the scatter unscaled 0.79
    and 0.51 (its contrast terms, which matter in haze, are the haze tests' to check)."""
    sim = simulate(Scenario(seed=4).replace(approach={"start_distance_m": 2600.0,
                                                      "end_distance_m": 300.0}))
    tracker = LineTracker(sim.camera, sim.runway)
    rng = np.random.default_rng(5)
    z = {"frame": [], "filter": [], "scatter": []}
    for f in sim.frames[::16]:
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        det = tracker.track(sim.image(f), *_prior(f, rng, sim.runway))
        assert det.found, det.reason
        for name, line in det.lines.items():
            true = getattr(truth.lines, name)
            for key, stated in (("frame", line), ("filter", line.for_filter()),
                                ("scatter", tracker.scatter_line(det.fits[name]))):
                point, s_angle, s_offset = stated.local_uncertainty()
                z[key].append((true.distance(point[None])[0] / s_offset,
                               ((line.theta - true.theta + np.pi / 2) % np.pi - np.pi / 2)
                               / s_angle))
    offset, angle = np.var(z["frame"], axis=0)
    assert 0.7 < offset < 1.5 and 0.7 < angle < 1.5 and np.abs(z["frame"]).max() < 5.0, (offset, angle)
    assert np.all(np.var(z["filter"], axis=0) < 0.3), np.var(z["filter"], axis=0)
    assert np.all(np.var(z["scatter"], axis=0)[0] > 4.0), np.var(z["scatter"], axis=0)


def test_the_scatter_covariance_is_the_filter_covariance_without_its_floors(approach):
    """LineTracker.scatter_line (what ``tools.bench_detect covariance`` compares the stated σ
    with): with the floors at zero it is the covariance for a filter (``filter_cov``); with them,
    the filter's offset variance is the scatter's plus at least the offset floor's square, about
    the same point."""
    f = approach.frames[200]
    R, p, cov = _prior(f, np.random.default_rng(3), approach.runway)
    bare = DetectorConfig(offset_floor_px=(0.0, 0.0), end_floor_px=0.0, unresolved_bias=(0.0, 0.0))
    for config in (bare, DetectorConfig()):
        tracker = LineTracker(approach.camera, approach.runway, config)
        det = tracker.track(approach.image(f), R, p, cov)
        assert det.found, det.reason
        for name, fit in det.fits.items():
            stated, scatter = getattr(det.lines, name).for_filter(), tracker.scatter_line(fit)
            np.testing.assert_allclose(scatter.coeffs, stated.coeffs)
            point, _, s_offset = stated.local_uncertainty()
            point_scatter, _, s_scatter = scatter.local_uncertainty()
            if config is bare:
                np.testing.assert_allclose(scatter.cov, stated.cov, rtol=1e-12)
            else:
                floor = config.offset_floor_px[name == "threshold"]
                assert s_offset**2 - s_scatter**2 >= floor**2 * (1 - 1e-9)
                np.testing.assert_allclose(point, point_scatter, atol=1e-6)


def test_a_filter_can_be_given_the_frames_own_covariance_scaled(approach):
    """``filter_covariance = "frame"``: a line's ``filter_cov`` is its frame covariance times
    ``filter_frame_scale``²; by default it is the floored one, wider in clear air."""
    f = approach.frames[200]
    prior = _prior(f, np.random.default_rng(3), approach.runway)
    frame = LineTracker(approach.camera, approach.runway,
                        DetectorConfig(filter_covariance="frame", filter_frame_scale=3.0)
                        ).track(approach.image(f), *prior)
    floors = LineTracker(approach.camera, approach.runway).track(approach.image(f), *prior)
    assert frame.found and floors.found
    for name, line in frame.lines.items():
        np.testing.assert_allclose(line.filter_cov, 9.0 * line.cov, rtol=1e-12)
        default = getattr(floors.lines, name)
        np.testing.assert_allclose(default.cov, line.cov, rtol=1e-12)
        assert default.for_filter().local_uncertainty()[2] > default.local_uncertainty()[2]


def test_the_calibration_models_the_covariance_the_tracker_states(approach):
    """``tools.line_calibration`` fits the frame model through :func:`frame_error_variances`
    on what it reads off a detection (``line_terms``): on a tracked frame those give each
    line's stated σ of offset and angle."""
    from tools.line_calibration import line_terms

    f = approach.frames[200]
    tracker = LineTracker(approach.camera, approach.runway)
    det = tracker.track(approach.image(f), *_prior(f, np.random.default_rng(3), approach.runway))
    assert det.found, det.reason
    for name, line in det.lines.items():
        var_offset, var_angle = frame_error_variances(tracker.config, *line_terms(tracker, det, name))
        _, s_angle, s_offset = line.local_uncertainty()
        np.testing.assert_allclose([var_offset, var_angle], [s_offset**2, s_angle**2], rtol=1e-9)


def test_a_stripes_drifts_are_carried_through_the_lines_fit():
    """:func:`stripe_drifts` states what points drifting outward by ``max(0, 0.35 - w)`` (a
    thin stripe) or inward by ``inward_px`` (lone inner-flank peaks, here the far half's) do to
    the total-least-squares line through them: its offset at their centre and its tilt, the
    same as fitting the drifted points (``fit_line``) to 1e-3 of the drift."""
    rng = np.random.default_rng(11)
    u = np.sort(rng.uniform(-40.0, 25.0, 60))  # positions along an edge, px
    widths = np.interp(u, [-40.0, 25.0], [0.6, 0.12])  # the stripe thinning toward the far end
    inward = np.where(u > 0.0, widths, 0.0)
    direction = np.array([np.cos(1.1), np.sin(1.1)])
    normal = np.array([-direction[1], direction[0]])
    base = np.array([300.0, 200.0]) + u[:, None] * direction
    config = DetectorConfig()
    drifts = stripe_drifts(config, widths, inward, u)
    for drift, (offset, tilt) in ((np.maximum(config.thin_stripe_px - widths, 0.0), drifts[:2]),
                                  (inward, drifts[2:])):
        true, moved = fit_line(base, 1.0), fit_line(base + drift[:, None] * normal, 1.0)
        assert offset > 0.04 and abs(tilt) > 1e-3
        centre = base.mean(axis=0)
        np.testing.assert_allclose(abs(moved.distance(centre[None])[0]), offset, rtol=1e-3)
        angle = (moved.theta - true.theta + np.pi / 2) % np.pi - np.pi / 2
        np.testing.assert_allclose(abs(angle), abs(tilt), rtol=1e-3)
    assert np.all(stripe_drifts(config, np.full(10, 0.5), np.zeros(10), np.arange(10.0)) == 0.0)


def test_only_lone_inner_flank_peaks_may_lie_inward():
    """:attr:`LineFit.inward_px`: 2 km out in haze both edges come from the inner flank; the
    points whose peak has no outer flank to partner it stand for the boundary and may lie a
    stripe's width inward, those the stripe model turned into the outer side do not, and with
    :attr:`DetectorConfig.lone_inner_flank_model` none do (measured: 60 % and 57 % of the
    inliers lone, 0 with the model). In clear air (outer flanks) none."""
    for render, config, lone in (("haze", DetectorConfig(), True),
                                 ("haze", DetectorConfig(lone_inner_flank_model=True), False),
                                 ("clear", DetectorConfig(), False)):
        sim, _, image = _rendered_frame(0, 580, render=RENDER_PRESETS[render])
        f = sim.frames[580]
        det = LineTracker(sim.camera, sim.runway, config).track(
            image, f.R_cw, f.position_w, np.diag([0.3e-3**2] * 3 + [0.5**2] * 3))
        assert det.found
        for side in ("left", "right"):
            fit = det.fits[side]
            share = np.mean(fit.inward_px[fit.inliers] > 0)
            assert (0.4 < share < 0.8) if lone else share == 0.0, (render, side, share)
            assert np.all((fit.inward_px == 0) | (fit.inward_px == fit.stripe_px))


def test_a_hypothesis_is_judged_by_the_runway_it_shows(approach):
    """judge_hypothesis, acquisition's judgement of each hypothesis it tracks: the true pose
    800 m out shows the runway conclusively; moved 180 m to either side, one runway onto the
    parallel taxiway, its lines are refused."""
    f = next(f for f in approach.frames if f.position_w[1] - approach.runway.half_length < 800)
    truth = frame_truth(approach.camera, approach.runway, f.R_cw, f.position_w)
    frame = prepare_frame(approach.image(f), approach.camera, approach.runway)
    verdict = judge_hypothesis(f.R_cw, f.position_w, frame, approach.camera, approach.runway,
                               ApproachPrior())
    assert verdict.rejected is None and verdict.conclusive and verdict.score > 0
    assert np.max(_corner_errors(verdict.detection.lines, truth)) < 1.0
    for side in (-180.0, 180.0):
        moved = f.position_w + approach.runway.R_wr @ np.array([side, 0.0, 0.0])
        other = judge_hypothesis(f.R_cw, moved, frame, approach.camera, approach.runway,
                                 ApproachPrior())
        assert other.rejected is not None and not other.conclusive


def test_distortion_is_handled_through_the_camera_model():
    sim = simulate(Scenario(seed=3).replace(
        camera={"width": 640, "height": 360, "distortion": (-0.25, 0.08, 0.0, 0.0, 0.0),
                "mount_pitch_deg": -12.0, "mount_yaw_deg": -12.0},
        approach={"start_distance_m": 900.0, "duration_s": 0.5}))
    f = sim.frames[0]
    truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
    det = LineTracker(sim.camera, sim.runway).track(sim.image(f), f.R_cw, f.position_w)
    assert det.found
    assert np.max(_corner_errors(det.lines, truth)) < 0.6
    # the same image read as if undistorted misses by pixels
    naive = LineTracker(sim.camera.ideal, sim.runway).track(sim.image(f), f.R_cw, f.position_w)
    assert not naive.found or np.max(_corner_errors(naive.lines, truth)) > 1.0


def test_not_found_says_why(approach):
    tracker = LineTracker(approach.camera, approach.runway)
    f = approach.frames[100]
    img = approach.image(f)
    turned = f.R_cw @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° yaw
    assert tracker.track(img, turned, f.position_w).reason == OUT_OF_VIEW
    far = f.position_w + np.array([0.0, 9000.0, -400.0])
    assert tracker.track(img, f.R_cw, far).reason == TOO_SMALL
    flat = np.full_like(img, 120)
    assert tracker.track(flat, f.R_cw, f.position_w).reason == LOW_CONTRAST
    assert acquire(flat, approach.camera, approach.runway).reason in (LOW_CONTRAST, INCONSISTENT)
    # bright rows only: segments, but none steep enough for an edge (once an argmax of nothing)
    rows = flat.copy()
    rows[60:300:40] = 250
    assert len(find_segments(rows, approach.camera)) >= 2
    assert acquire(rows, approach.camera, approach.runway).reason == INCONSISTENT
    with pytest.raises(InvalidInputError, match="does not match"):
        tracker.track(img[:100], f.R_cw, f.position_w)
    with pytest.raises(InvalidInputError, match="positive"):
        LineTracker(approach.camera, approach.runway, DetectorConfig(step_px=0.0))


def test_acquisition_without_a_prior(approach):
    """Found without any pose from 800 m in, and right (farther out it misses or errs in some
    frames: docs/BENCHMARKS.md has the rates)."""
    found = wrong = 0
    frames = [f for f in approach.frames[::30] if f.position_w[1] - approach.runway.half_length < 800]
    for f in frames:
        truth = frame_truth(approach.camera, approach.runway, f.R_cw, f.position_w)
        det = acquire(approach.image(f), approach.camera, approach.runway)
        if det.found:
            if np.max(_corner_errors(det.lines, truth)) < 2.0:
                found += 1
            else:
                wrong += 1
    assert len(frames) >= 5 and found == len(frames) and wrong == 0, (found, wrong, len(frames))


def test_acquisition_ranks_as_many_hypotheses_as_a_busy_frame_has(approach):
    """The hypotheses of a frame are ranked in one remap: 500 of them (240 samples each) are
    more rows than OpenCV's remap takes in one column. Each pose's centreline contrast is the
    one it has alone."""
    from vision.detect.acquisition import _centreline_contrasts

    f = next(f for f in approach.frames if f.position_w[1] - approach.runway.half_length < 800)
    img = approach.image(f).astype(np.float32)
    one = _centreline_contrasts(img, approach.camera, approach.runway, f.R_cw[None], f.position_w[None])
    many = _centreline_contrasts(img, approach.camera, approach.runway, np.repeat(f.R_cw[None], 500, 0),
                                 np.repeat(f.position_w[None], 500, 0))
    assert one[0] > 5.0  # the true pose sees the centreline
    np.testing.assert_array_equal(many, one[0])


@pytest.mark.parametrize("seed, crosswind_mps, index", [(1, 0.0, 672), (1, 10.0, 560)])
def test_acquisition_tracks_the_runway_among_its_first_hypotheses(seed, crosswind_mps, index):
    """1.6 and 2.0 km out (1280x720), the runway's hypothesis has its threshold where its edges'
    segments end, short of the bars: their step then seems to overhang its edges. With the
    overhang's full weight in the ranking it came tenth and twelfth, behind edges without a
    centreline, and the five tracked missed it."""
    sim = simulate(Scenario(seed=seed).replace(approach={"crosswind_mps": crosswind_mps}))
    f = sim.frames[index]
    truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
    det = acquire(sim.image(f), sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 1.0


def _one_percent_prior(camera, runway, R_cw, position_w):
    """The hypotheses' prior before it was stated in the image: 1 mrad, and 1 % of the
    distance + 0.5 m in every axis."""
    distance = float(np.linalg.norm(position_w - runway.corners_w[:2].mean(axis=0)))
    return np.diag([1e-3**2] * 3 + [(0.01 * distance + 0.5) ** 2] * 3)


def test_acquisition_refuses_a_threshold_its_stripes_do_not_match(monkeypatch):
    """190 m out (1280x720), with hypotheses tracked under the 1 % prior, the first six are one
    runway whose threshold runs along the stopway's last chevron at one end: 8.8 px off at that
    corner. Its stripes match the Annex 14 pattern at 0.34 and refute it; they do not count
    against the five tracked, and the eighth, the runway, wins. Without the check the chevron's
    threshold wins. (The prior stated in the image keeps that threshold off the chevron: the
    1 % one stands for any prior loose enough to reach it.)"""
    import vision.detect.acquisition as acquisition
    from vision.detect import ApproachPrior

    monkeypatch.setattr(acquisition, "hypothesis_covariance", _one_percent_prior)
    sim, truth, image = _rendered_frame(0, 1088)
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 0.5
    unchecked = acquire(image, sim.camera, sim.runway, prior=ApproachPrior(min_match=0.0))
    assert np.max(_corner_errors(unchecked.lines, truth)) > 5.0


def test_acquisition_does_not_track_hypotheses_whose_edges_are_too_short(monkeypatch):
    """3.9 km out the best-ranked hypotheses are runways about a hundred metres away made of
    two short segments (their edges under 15 % of the threshold width they imply), each of
    which fails when tracked. At the first ridge level only the two further down whose edges
    are long enough are tracked; unchecked, the five best-ranked are. The verdict is the same."""
    import vision.detect.acquisition as acquisition

    sim = simulate(Scenario(seed=0))
    image = sim.image(sim.frames[38])
    monkeypatch.setattr(acquisition, "RIDGE_LEVELS", acquisition.RIDGE_LEVELS[:1])
    ranked = acquisition.rank_hypotheses(image, sim.camera, sim.runway)
    shares = []
    track = LineTracker.track

    def recorded(self, img, R_cw, p, *args, **kwargs):
        k = int(np.argmin(np.abs(ranked.position_w - p).max(axis=1)))
        shares.append(float(ranked.edge_share[k]))
        return track(self, img, R_cw, p, *args, **kwargs)

    monkeypatch.setattr(LineTracker, "track", recorded)
    results, floor = {}, acquisition.MIN_EDGE_SHARE
    for key, share in (("checked", floor), ("unchecked", 0.0)):
        monkeypatch.setattr(acquisition, "MIN_EDGE_SHARE", share)
        shares.clear()
        results[key] = (acquire(image, sim.camera, sim.runway).found, len(shares),
                        min(shares) >= floor)
    assert results == {"checked": (False, 2, True), "unchecked": (False, 5, False)}, results


@pytest.mark.parametrize("condition, index, verdict", [("low-sun", 416, "right"),
                                                       ("crosswind", 336, "none")])
def test_far_hypotheses_are_tracked_with_a_prior_stated_in_the_image(condition, index, verdict,
                                                                      monkeypatch):
    """2.5-2.8 km out a hypothesis's threshold, tracked with a prior of 1 % of the distance
    (11 px across and up), was searched up to 40 px either side, the runway's whole length
    there, and settled on other markings: at 2.5 km (low sun) the runway was lost, at 2.8 km
    (crosswind) a threshold 33 px off was taken. With the prior stated in the image the first
    is found and the second refused."""
    import vision.detect.acquisition as acquisition

    changes = ({"render": RENDER_PRESETS["low-sun"]} if condition == "low-sun"
               else {"approach": {"crosswind_mps": 10.0}})
    sim, truth, image = _rendered_frame(0, index, **changes)

    def verdict_of(det) -> str:
        if not det.found:
            return "none"
        return "right" if np.max(_corner_errors(det.lines, truth)) < 2.0 else "wrong"

    assert verdict_of(acquire(image, sim.camera, sim.runway)) == verdict
    # at the first ridge level alone: the next one finds the first frame's runway either way
    monkeypatch.setattr(acquisition, "RIDGE_LEVELS", acquisition.RIDGE_LEVELS[:1])
    assert verdict_of(acquire(image, sim.camera, sim.runway)) == verdict
    monkeypatch.setattr(acquisition, "hypothesis_covariance", _one_percent_prior)
    assert verdict_of(acquire(image, sim.camera, sim.runway)) == {"right": "none",
                                                                 "none": "wrong"}[verdict]


def test_far_edges_beyond_the_forty_longest_segments_are_paired():
    """2.8 km out (clear air) the runway's edges are short: among the frame's 60 longest ridge
    segments, not its 40 longest. Acquisition pairs the 60 longest and finds the runway; with
    40 it finds none."""
    from tools.bench_detect import _edges_among
    from vision.detect import MAX_SEGMENTS, find_segments

    sim, truth, image = _rendered_frame(0, 352)

    def edges_among(n: int) -> bool:
        segments = sorted(find_segments(image, sim.camera), key=lambda s: -s.length)[:n]
        return _edges_among(segments, truth.corners_ideal)

    assert MAX_SEGMENTS == 60 and edges_among(60) and not edges_among(40)
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 2.0
    assert not acquire(image, sim.camera, sim.runway, max_segments=40).found


def test_a_hazy_frame_with_few_segments_is_searched_again_at_a_lower_level(monkeypatch):
    """1.5 km out in haze (6 km visibility) the ridge stage gives 24 segments at 5σ and no
    runway among them: searched again at 3.5σ, a conclusive runway is found. At 5σ alone it
    is not."""
    import vision.detect.acquisition as acquisition

    sim, truth, image = _rendered_frame(0, 704, render=RENDER_PRESETS["haze"])
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 2.0
    assert len(acquisition.find_segments(image, sim.camera)) == 24
    monkeypatch.setattr(acquisition, "RIDGE_LEVELS", acquisition.RIDGE_LEVELS[:2])
    assert acquire(image, sim.camera, sim.runway).found
    monkeypatch.setattr(acquisition, "RIDGE_LEVELS", acquisition.RIDGE_LEVELS[:1])
    assert not acquire(image, sim.camera, sim.runway).found


def test_hypotheses_not_worth_a_track_do_not_take_the_runways_place():
    """2.8 km out in clear air most of the best-ranked hypotheses are pairs of segments too
    short for the threshold they imply (not tracked, :data:`MIN_EDGE_SHARE`). They used to
    count against ``max_hypotheses``: the runway, ranked below five of them, was never tracked.
    Now only those worth a track count, and it is found."""
    import vision.detect.acquisition as acquisition

    sim, truth, image = _rendered_frame(0, 336)
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 2.0
    ranked = acquisition.rank_hypotheses(image, sim.camera, sim.runway)
    right = [k for k in range(len(ranked))
             if np.max(np.abs(frame_truth(sim.camera, sim.runway, ranked.R_cw[k],
                                          ranked.position_w[k]).corners_ideal[:2]
                              - truth.corners_ideal[:2])) < 4.0]
    assert right and right[0] >= 5, right  # beyond the first max_hypotheses places
    worth = np.flatnonzero(ranked.edge_share >= acquisition.MIN_EDGE_SHARE)
    assert right[0] in worth[:5]


@pytest.mark.parametrize("seed, index, changes", [
    (0, 1120, {}),  # 78 m out
    (1, 384, {"approach": {"crosswind_mps": 10.0}})])  # 2650 m out, crabbed
def test_a_frame_with_many_segments_and_no_runway_is_searched_again(seed, index, changes,
                                                                    monkeypatch):
    """A frame where the first ridge level finds no runway is searched at the next whatever
    its count of segments. 78 m out the edge stripes' segments at 5σ end where the threshold
    bars begin, 50 px short of the threshold, and no threshold is found where they end; 2.65
    km out a crabbed runway's edges are among the 3.5σ segments only. With the former guard (no
    second level after 40 segments or more at 5σ) neither frame's runway is found."""
    import vision.detect.acquisition as acquisition

    sim, truth, image = _rendered_frame(seed, index, **changes)
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 2.0
    assert len(acquisition.find_segments(image, sim.camera)) >= 40
    monkeypatch.setattr(acquisition, "RIDGE_MIN_SEGMENTS", (40, 80))
    assert not acquire(image, sim.camera, sim.runway).found


@pytest.mark.parametrize("noise_dn", [6.0, 3.0])
def test_ridge_segments_smoothed_along_the_columns_rise_out_of_the_noise(noise_dn):
    """A far runway's edge stripe, 1 px wide, 60 px long and 12° from the columns, 2σ above a
    frame of σ 6 or 3 DN noise: in each of five noise draws the raw frame's top-hat at 3.5σ
    gives no segment along it; smoothed along the columns first (1.5 px), a segment lies on
    it. At 3 DN the smoothed top-hat's level is under the raw frame's 10 DN floor: the floor
    falls with the noise (:data:`RIDGE_FLOOR_DN`)."""
    from vision.camera import Camera
    from vision.detect import find_segments

    camera = Camera(500.0, 500.0, 320.0, 180.0, 640, 360)
    tilt = np.radians(12.0)
    start, normal = np.array([320.0, 150.0]), np.array([np.cos(tilt), -np.sin(tilt)])

    def along_stripe(segments) -> list[float]:
        return [s.length for s in segments
                if max(abs((s.a - start) @ normal), abs((s.b - start) @ normal)) < 1.5]

    for seed in range(5, 10):
        image = np.random.default_rng(seed).normal(100.0, noise_dn, (360, 640))
        for t in np.linspace(0.0, 60.0, 600):  # ten sub-samples a row, 2σ in all
            u, v = start + t * np.array([np.sin(tilt), np.cos(tilt)])
            image[round(v), round(u)] += 0.2 * noise_dn
        image = np.clip(image, 0, 255).astype(np.uint8)
        assert along_stripe(find_segments(image, camera, sigmas=3.5)) == [], seed
        assert max(along_stripe(find_segments(image, camera, sigmas=3.5, along_px=1.5)),
                   default=0.0) >= 15.0, seed


def test_a_frame_with_many_segments_at_a_lower_level_is_not_searched_further(monkeypatch):
    """3.6 km out in clear air (no runway found): 36 segments at 5σ, so the frame is searched
    again at 3.5σ, where it gives over 80: it is not short of contrast, and the smoothed level
    is not tried. Without that guard it is."""
    import vision.detect.acquisition as acquisition

    sim = simulate(Scenario(seed=0))
    image = sim.image(sim.frames[111])
    levels = []
    ranked = acquisition._ranked
    monkeypatch.setattr(acquisition, "_ranked",
                        lambda *a, **k: levels.append(k.get("level")) or ranked(*a, **k))
    assert not acquire(image, sim.camera, sim.runway).found
    assert levels == [None, acquisition.RIDGE_LEVELS[1]]
    levels.clear()
    monkeypatch.setattr(acquisition, "RIDGE_MIN_SEGMENTS", (40, 10**6))
    acquire(image, sim.camera, sim.runway)
    assert levels == [None, *acquisition.RIDGE_LEVELS[1:]]


def test_a_far_hazy_runway_is_found_among_segments_smoothed_along_the_columns(monkeypatch):
    """1.7 km out in haze the runway is found at the ridge stage's last level, smoothed along
    the columns (its edges' segments are not among the unsmoothed levels'); without that
    level it is not found."""
    import vision.detect.acquisition as acquisition

    sim, truth, image = _rendered_frame(0, 656, render=RENDER_PRESETS["haze"])
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 2.0
    assert acquisition.RIDGE_LEVELS[-1].along_px > 0
    monkeypatch.setattr(acquisition, "RIDGE_LEVELS", acquisition.RIDGE_LEVELS[:-1])
    assert not acquire(image, sim.camera, sim.runway).found


@pytest.mark.parametrize("seed, index", [(0, 704), (1, 560)])
def test_a_hazy_runways_centreline_is_judged_against_its_edges(seed, index):
    """1.5 and 2.0 km out in haze the tracked runway's centreline stands 1-3 DN above the
    pavement: less than the 3 DN a conclusive runway needed, but as much as its edges'
    gradient says paint is there (:attr:`ApproachPrior.conclusive_centreline_px`). With the
    absolute 3 DN it is not found."""
    from vision.detect import ApproachPrior

    sim, truth, image = _rendered_frame(seed, index, render=RENDER_PRESETS["haze"])
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 2.0
    absolute = ApproachPrior(conclusive_centreline_px=0.0, conclusive_centreline_dn=3.0)
    assert not acquire(image, sim.camera, sim.runway, prior=absolute).found


def test_the_lower_ridge_level_takes_only_a_conclusive_runway(monkeypatch):
    """640x360, 300 m out in haze: the frame gives few segments and no runway at 5σ; at 3.5σ
    in 0.5° bins its best hypothesis is a false runway (an edge 40 px off), which is not
    conclusive and is refused; taking the second level's best as the first level's is taken,
    it is accepted. The second level's own 1° bins, and the last level (smoothed along the
    columns), find the runway itself."""
    import vision.detect.acquisition as acquisition

    sim, truth, image = _rendered_frame(0, 1056, render=RENDER_PRESETS["haze"],
                                        camera={"width": 640, "height": 360})
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 2.0
    # the second level in 0.5° bins: in its own 1° bins it finds the runway itself
    first, second = acquisition.RIDGE_LEVELS[:2]
    monkeypatch.setattr(acquisition, "RIDGE_LEVELS",
                        (first, second._replace(angle_step=first.angle_step)))
    assert not acquire(image, sim.camera, sim.runway).found
    best = acquisition._best_hypothesis
    monkeypatch.setattr(acquisition, "_best_hypothesis",
                        lambda *a, **k: best(*a, **{**k, "conclusive_only": False}))
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) > 10.0
    monkeypatch.setattr(acquisition, "_best_hypothesis", best)
    monkeypatch.setattr(acquisition, "RIDGE_LEVELS", (first, second))
    det = acquire(image, sim.camera, sim.runway)
    assert det.found and np.max(_corner_errors(det.lines, truth)) < 2.0


def test_a_hypothesis_prior_moves_its_lines_by_the_pixels_it_states(approach):
    """A 1σ step of :func:`hypothesis_covariance` along each of its principal axes, applied to
    the true pose and projected: across, up and along the runway the threshold's corners move
    by ``sigma_px`` (to 5 %), and about the optical axis the threshold turns by
    ``sigma_roll``."""
    from vision.detect import hypothesis_covariance

    sim = approach
    for f in (sim.frames[0], sim.frames[len(sim.frames) // 2]):
        cov = hypothesis_covariance(sim.camera, sim.runway, f.R_cw, f.position_w,
                                    sigma_px=2.0, sigma_roll=0.05)
        base = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w).corners_ideal[:2]
        R_wr = sim.runway.R_wr
        position = cov[3:, 3:] - 0.25 * np.eye(3)  # without the 0.5 m floor
        for axis in range(3):
            step = np.zeros(6)
            step[3:] = R_wr[:, axis] * np.sqrt(R_wr[:, axis] @ position @ R_wr[:, axis])
            R, p = apply_pose_error(f.R_cw, f.position_w, step)
            moved = frame_truth(sim.camera, sim.runway, R, p).corners_ideal[:2]
            shift = np.linalg.norm(moved - base, axis=1).mean()
            assert shift == pytest.approx(2.0, rel=0.05), (axis, shift)
        attitude = cov[:3, :3] - 1e-6 * np.eye(3)
        axis_w = f.R_cw[2]
        step = np.concatenate([axis_w * np.sqrt(axis_w @ attitude @ axis_w), np.zeros(3)])
        R, p = apply_pose_error(f.R_cw, f.position_w, step)
        moved = frame_truth(sim.camera, sim.runway, R, p).corners_ideal[:2]
        turn = np.arctan2(*(moved[1] - moved[0])[::-1]) - np.arctan2(*(base[1] - base[0])[::-1])
        assert abs(turn) == pytest.approx(0.05, rel=0.01)


def _early_and_full(sim, frame, monkeypatch) -> dict:
    """Acquisition of ``frame`` as it is and with every ranked hypothesis tracked: for each, the
    hypotheses tracked and the largest distance of a true corner from its lines (px)."""
    from vision.detect import ApproachPrior

    truth = frame_truth(sim.camera, sim.runway, frame.R_cw, frame.position_w)
    image = sim.image(frame)
    calls = []
    track = LineTracker.track
    monkeypatch.setattr(LineTracker, "track",
                        lambda self, *a, **k: calls.append(1) or track(self, *a, **k))
    results = {}
    for key, prior in (("early", None), ("full", ApproachPrior(conclusive_match=0.0,
                                                               conclusive_alike=0.0))):
        calls.clear()
        det = acquire(image, sim.camera, sim.runway, prior=prior)
        results[key] = (len(calls), np.max(_corner_errors(det.lines, truth)))
    return results


def test_acquisition_stops_at_a_runway_with_a_centreline_and_edges_alike(approach, monkeypatch):
    """800 m out (640 px, the threshold stripes too narrow to match) the first hypothesis
    tracked has two edges alike and a centreline: the search ends there, with the lines the
    full search (every ranked hypothesis tracked) picks, within a pixel of the true corners."""
    f = next(f for f in approach.frames if f.position_w[1] - approach.runway.half_length < 800)
    results = _early_and_full(approach, f, monkeypatch)
    assert results["early"][0] == 1 and results["full"][0] >= 3, results
    assert results["early"][1] < 1.0 and abs(results["early"][1] - results["full"][1]) < 0.05, results


def test_acquisition_stops_at_a_runway_with_its_threshold_stripes(monkeypatch):
    """430 m out (1280 px) the first hypothesis tracked shows the Annex 14 threshold stripes
    (pattern match 0.91) and two edges alike: the search ends there. Its lines are within
    0.25 px of the true corners, like those the full search picks (another hypothesis's
    track: 0.11 against 0.03 px)."""
    sim = simulate(Scenario(seed=0))
    results = _early_and_full(sim, sim.frames[1020], monkeypatch)
    assert results["early"][0] == 1 and results["full"][0] >= 3, results
    assert results["early"][1] < 0.25 and results["full"][1] < 0.25, results


def test_half_a_runway_has_unlike_edges(approach):
    """The left edge and the centreline, solved as a runway, give a pose whose two edges look
    unlike (pavement beyond the centreline, ground beyond the edge); the true pose's look alike."""
    import cv2

    from vision.detect.acquisition import _edge_symmetries
    from vision.lines import ImageLine, RunwayLines
    from vision.pose import solve_pose

    f = next(f for f in approach.frames if f.position_w[1] - approach.runway.half_length < 800)
    cam, runway = approach.camera, approach.runway
    truth = frame_truth(cam, runway, f.R_cw, f.position_w)
    c = runway.corners_w
    centre = cam.project(np.stack([(c[0] + c[1]) / 2, (c[3] + c[2]) / 2]), f.R_cw, f.position_w,
                         distort=False)
    half = solve_pose(RunwayLines(truth.lines.left, ImageLine.through(*centre),
                                  truth.lines.threshold), cam.ideal, runway)
    img = cv2.GaussianBlur(approach.image(f).astype(np.float32), (3, 3), 0.7)
    alike = _edge_symmetries(img, cam, runway, np.stack([f.R_cw, half.R_cw]),
                             np.stack([f.position_w, half.position_w]))
    assert alike[0] > 0.9 and alike[1] < 0.45, alike  # 0.97 and 0.35


@pytest.fixture(scope="module")
def near_threshold():
    """A 640x360 frame 90 m out, lightly blurred as acquisition samples it, with its true pose
    and the pose that puts the threshold 28 m in (on the designation's near side):
    ``(sim, image, true pose, pose on the designation)``."""
    import cv2

    from vision.pose import CameraPose

    sim = simulate(Scenario(seed=1).replace(camera={"width": 640, "height": 360},
                                            approach={"start_distance_m": 90.0,
                                                      "end_distance_m": 70.0}),
                   observe_frames=False)
    f, c = sim.frames[0], sim.runway.corners_w
    img = cv2.GaussianBlur(sim.image(f).astype(np.float32), (3, 3), 0.7)
    along = (c[3] - c[0]) / np.linalg.norm(c[3] - c[0])
    return (sim, img, CameraPose(f.R_cw, f.position_w),
            CameraPose(f.R_cw, f.position_w - 28.0 * along))


def test_a_threshold_with_the_bars_before_it_is_refused(near_threshold):
    """78 m out the threshold can be fitted on the designation's near side, 28 m in, the bars
    then lying before it: the pose that puts the threshold there sees the bars before it; the
    true pose sees them after it (the stopway's chevrons before it do not count as bars)."""
    from vision.detect.acquisition import _stripes_before_threshold

    sim, img, true, on_designation = near_threshold
    assert not _stripes_before_threshold(img, sim.camera, sim.runway, true)
    assert _stripes_before_threshold(img, sim.camera, sim.runway, on_designation)


def test_threshold_stripes_follow_annex_14():
    """A 45 m runway: 12 stripes of (45 - 6) / 24 m from 3 m inside each edge, the spaces as
    wide, the middle one double (ICAO Annex 14, 5.2.4; the renderer draws these)."""
    from vision.detect.acquisition import _threshold_pattern
    from vision.runway import Runway

    runway = Runway.from_dimensions(3000.0, 45.0)
    u = (np.arange(45000) + 0.5) / 45000  # 1 mm steps
    pattern = _threshold_pattern(runway, u)
    starts = np.flatnonzero(np.diff(np.concatenate([[0.0], pattern])) > 0)
    ends = np.flatnonzero(np.diff(np.concatenate([pattern, [0.0]])) < 0)
    assert len(starts) == 12
    np.testing.assert_allclose((ends - starts + 1) / 1000.0, 39.0 / 24.0, atol=2e-3)
    np.testing.assert_allclose((starts[1:6] - ends[:5] - 1) / 1000.0, 39.0 / 24.0, atol=2e-3)
    assert abs(starts[0] / 1000.0 - 3.0) < 2e-3 and abs(45.0 - (ends[-1] + 1) / 1000.0 - 3.0) < 2e-3
    assert abs((starts[6] - ends[5] - 1) / 1000.0 - 2 * 39.0 / 24.0) < 2e-3


def test_the_threshold_stripes_are_matched_where_the_threshold_is(near_threshold):
    """90 m out, the pavement 8 and 16 m inside the true threshold matches the Annex 14 stripes;
    inside a threshold put 28 m in (the designation's near side) it does not."""
    from vision.detect.acquisition import _threshold_pattern_match

    sim, img, true_pose, on_designation = near_threshold
    true = _threshold_pattern_match(img, sim.camera, sim.runway, true_pose)
    inside = _threshold_pattern_match(img, sim.camera, sim.runway, on_designation)
    assert true > 0.8 and inside < 0.2, (true, inside)


def test_predicted_corner_covariance_against_sampling(approach):
    """The first-order corner covariance against the spread of corners of sampled poses."""
    f = approach.frames[50]
    cov = np.diag([1e-3**2] * 3 + [2.0**2] * 3)
    _, C = predicted_corners(approach.camera, approach.runway, f.R_cw, f.position_w, cov)
    rng = np.random.default_rng(1)
    samples = np.array([approach.camera.project(
        approach.runway.corners_w, *apply_pose_error(f.R_cw, f.position_w,
                                                     rng.multivariate_normal(np.zeros(6), cov)),
        distort=False).ravel() for _ in range(2000)])
    np.testing.assert_allclose(np.sqrt(np.diag(C)), samples.std(axis=0), rtol=0.08)


def test_search_sigma_along_a_line_against_sampled_corners(approach):
    """σ of a predicted line's displacement along its normal at fractions of its length (the
    search window's half-width) against the spread of that displacement over corners sampled
    from a correlated 8x8 covariance: the two end corners' cross-covariance included."""
    rng = np.random.default_rng(6)
    A = rng.normal(size=(8, 8))
    cov = A @ A.T
    normal = np.array([0.6, 0.8])
    s = np.linspace(0.0, 1.0, 5)
    tracker = LineTracker(approach.camera, approach.runway)
    got = tracker._normal_sigma("left", s, normal, cov)  # corners 0 (threshold) and 3 (far)
    d = rng.multivariate_normal(np.zeros(8), cov, size=20000).reshape(-1, 4, 2)
    shift = ((1 - s)[None, :, None] * d[:, None, 0] + s[None, :, None] * d[:, None, 3]) @ normal
    np.testing.assert_allclose(got, shift.std(axis=0), rtol=0.02)


def test_predicted_corner_covariance_against_central_differences(approach):
    """The analytic corner Jacobian against central differences of the projection itself, the
    whole 8x8 covariance (cross terms and signs included)."""
    f = approach.frames[50]
    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 6)) * np.array([1e-3] * 3 + [2.0] * 3)
    cov = A @ A.T
    _, C = predicted_corners(approach.camera, approach.runway, f.R_cw, f.position_w, cov)
    J = np.empty((8, 6))
    for k in range(6):
        step = np.zeros(6)
        step[k] = 1e-6 if k < 3 else 1e-3
        plus, minus = (approach.camera.project(approach.runway.corners_w,
                                               *apply_pose_error(f.R_cw, f.position_w, sign * step),
                                               distort=False) for sign in (1.0, -1.0))
        J[:, k] = (plus - minus).ravel() / (2 * step[k])
    np.testing.assert_allclose(C, J @ cov @ J.T, rtol=1e-5, atol=1e-9 * np.abs(C).max())


def test_distort_ideal_inverts_undistort():
    sim = simulate(Scenario(seed=3).replace(
        camera={"width": 640, "height": 360, "distortion": (-0.2, 0.05, 0.001, -0.001, 0.0)},
        approach={"duration_s": 0.2}), observe_frames=False)
    px = np.random.default_rng(2).uniform([0, 0], [639, 359], (50, 2))
    np.testing.assert_allclose(sim.camera.undistort(distort_ideal(sim.camera, px)), px, atol=1e-6)


def test_edges_have_no_shared_bias(approach):
    """What every frame shares, a filter cannot average away: the edges' outward error over
    the approach, mean and spread. On the renderer's converged markings the stripe model with
    level ground outside gives +0.13 / 0.06 px (a shoulder brighter than the grass beyond it
    pulls the step outward), with the ground's slope fitted +0.03 / 0.07."""
    tracker = LineTracker(approach.camera, approach.runway)
    errors = []
    for f in approach.frames[::24]:
        truth = frame_truth(approach.camera, approach.runway, f.R_cw, f.position_w)
        det = tracker.track(approach.image(f), f.R_cw, f.position_w,
                            np.diag([0.3e-3**2] * 3 + [0.5**2] * 3))
        for name, inside in (("left", 1), ("right", 0)):
            line, true = getattr(det.lines, name), getattr(truth.lines, name)
            point, _, _ = line.local_uncertainty()
            outward = -np.sign(true.distance(truth.corners_ideal[[inside]])[0])
            errors.append(outward * true.distance(point[None])[0])
    assert abs(np.mean(errors)) < 0.04 and np.std(errors) < 0.1, (np.mean(errors), np.std(errors))


def test_the_edges_alone_once_the_threshold_leaves_the_image():
    """The last 80 m (issue 7, B4): the threshold leaves the bottom of the image, the edges are
    still tracked, within 0.3 px of the truth where their uncertainty is stated."""
    sim = simulate(Scenario(seed=3).replace(camera={"width": 640, "height": 360},
                                            approach={"start_distance_m": 80.0,
                                                      "end_distance_m": 0.0}))
    tracker = LineTracker(sim.camera, sim.runway)
    rng = np.random.default_rng(2)
    edges_only = 0
    for f in sim.frames[::3]:
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        R, p, cov = _prior(f, rng, sim.runway)
        det = tracker.track(sim.image(f), R, p, cov)
        assert det.found, det.reason
        assert (det.lines.threshold is None) == (not f.visible)
        edges_only += det.lines.threshold is None
        for name in ("left", "right"):
            line = getattr(det.lines, name)
            point, s_angle, _ = line.local_uncertainty()
            true = getattr(truth.lines, name)
            assert abs(true.distance(point[None])[0]) < 0.3
            assert abs((line.theta - true.theta + np.pi / 2) % np.pi - np.pi / 2) < 3.5 * s_angle
        # the simulator observes the same frames, its lines without a threshold too
        assert (f.observation.lines.threshold is None) == (det.lines.threshold is None)
    assert edges_only >= 3


def _threshold_angle_errors(seed, config):
    """Tracked thresholds' angle errors in their own σ, 150-500 m out (where a chevron or the
    bars' far end can draw the fit), from a filter-like prior: (frames, kept, z)."""
    sim = simulate(Scenario(seed=seed).replace(approach={"start_distance_m": 700.0}))
    tracker = LineTracker(sim.camera, sim.runway, config)
    rng = np.random.default_rng([seed, 17])
    frames, z = 0, []
    for f in sim.frames[::4]:
        d = float(f.position_w[1] - sim.runway.half_length)
        if not 150 <= d < 500:
            continue
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        cov = np.diag([0.3e-3**2] * 3 + [(0.3 + 5e-4 * d) ** 2] * 3)
        R, p = apply_pose_error(f.R_cw, f.position_w, rng.multivariate_normal(np.zeros(6), cov))
        det = tracker.track(sim.image(f), R, p, cov)
        frames += 1
        if det.found and det.lines.threshold is not None:
            line, true = det.lines.threshold, truth.lines.threshold
            _, s_angle, _ = line.for_filter().local_uncertainty()  # the σ the check is made with
            z.append(((line.theta - true.theta + np.pi / 2) % np.pi - np.pi / 2) / s_angle)
    return frames, np.array(z)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_tilted_threshold_is_dropped_against_the_predicted_angle(seed):
    """Without the angle check some thresholds are a straight line through the threshold on one
    side and a neighbouring feature on the other, tilted by 9-11 of their own σ (measured 10.7
    and 8.6; 17 and 30 with a profile every 2 px, ``threshold_spacing_px``); with it the frame
    keeps its edges, the thresholds kept have the angle variance their covariance says
    (measured 1.55, 0.44) and nearly all are kept (24 of 25 each; 20 and 23 at 2 px)."""
    frames, z = _threshold_angle_errors(seed, DetectorConfig(threshold_angle_sigmas=0.0))
    assert len(z) == frames and np.abs(z).max() > 8.0
    frames, z = _threshold_angle_errors(seed, DetectorConfig())
    assert len(z) >= 0.7 * frames and np.abs(z).max() < 5.0 and 0.4 <= np.var(z) <= 1.6, z


def _edge_bias_in_haze(config, width: int = 1280, near: float = 1000.0, far: float = 2000.0):
    """Mean outward error (px) of the tracked edges, ``near``-``far`` m out in 6 km
    visibility, from the true pose (a ``width`` px camera, every 12th frame)."""
    sim = simulate(Scenario(seed=2).replace(
        camera={"width": width, "height": width * 9 // 16},
        approach={"start_distance_m": far + 100.0}, render=RENDER_PRESETS["haze"]))
    tracker = LineTracker(sim.camera, sim.runway, config)
    inside = {"left": 1, "right": 0}
    errors = []
    for f in sim.frames[::12]:
        d = float(f.position_w[1] - sim.runway.half_length)
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        if not (near <= d < far and truth.in_view):
            continue
        det = tracker.track(sim.image(f), f.R_cw, f.position_w,
                            np.diag([0.3e-3**2] * 3 + [0.5**2] * 3))
        assert det.found, det.reason
        for name, corner in inside.items():
            point, _, _ = getattr(det.lines, name).local_uncertainty()
            true = getattr(truth.lines, name)
            outward = -np.sign(true.distance(truth.corners_ideal[[corner]])[0])
            errors.append(outward * true.distance(point[None])[0])
    return np.array(errors)


def test_edges_in_haze_are_not_taken_inward():
    """In haze the side stripes' dark outer flank falls below an absolute gradient floor and the
    bright inner flank was taken, 0.80 px inward (measured, 48 edge fits); the floor that follows
    each profile's own gradient noise takes the outer side (measured -0.03 px), and so, on its
    own, does the stripe model fitted from the inner flank (-0.15 px)."""
    assert _edge_bias_in_haze(DetectorConfig(floor_noise_factor=0.0,
                                             inner_flank_stripes=False)).mean() < -0.5
    assert abs(_edge_bias_in_haze(DetectorConfig(floor_noise_factor=0.0)).mean()) < 0.25
    assert abs(_edge_bias_in_haze(DetectorConfig()).mean()) < 0.25


def test_field_boundaries_converging_like_a_runway_are_not_acquired():
    """3 km out over seed 3's field grid, turned to the runway, two field boundaries converge like
    a runway's edges with a third across them: a triangle 250-350 px wide, consistent from frame
    to frame, that solves to a pose 2.8 km nearer than the truth (the false lock of
    docs/BENCHMARKS.md § "Detected lines"). A runway that wide in the image would show its
    threshold bars or its centreline; these lines show neither, so they are not a runway. (Ten
    hypotheses are tracked, not the default five: ranked first by their centrelines, the
    triangles are now seldom among the first five at all. The threshold stripes' check, which
    refutes them too, is off in both runs: this is the markings' check. On its own, in a third
    run, the stripes' check takes no false runway and refutes one on a frame at least; on the
    others the runway itself is found, 3 km out, since the second ridge level's 1° bins.)"""
    from vision.detect import ApproachPrior

    sim = simulate(Scenario(seed=3).replace(approach={"start_distance_m": 3040.0,
                                                      "end_distance_m": 2900.0}))
    frames = sim.frames[::8][:3]
    checked = ApproachPrior(min_match=0.0)
    unchecked = ApproachPrior(markings_from_px=0.0, min_match=0.0)
    wrong = {"checked": 0, "unchecked": 0, "stripes": 0}
    refuted = 0  # by the stripes alone, which say so
    for f in frames:
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        image = sim.image(f)
        stripes = ApproachPrior(markings_from_px=0.0)
        for key, prior in (("checked", checked), ("unchecked", unchecked), ("stripes", stripes)):
            det = acquire(image, sim.camera, sim.runway, prior=prior, max_hypotheses=10)
            wrong[key] += det.found and np.max(_corner_errors(det.lines, truth)) >= 2.0
            refuted += key == "stripes" and not det.found and det.reason == UNLIKE_ANNEX_14
    assert wrong["checked"] == 0 and wrong["stripes"] == 0 and wrong["unchecked"] >= 2, wrong
    assert refuted >= 1


def test_segment_methods_and_their_union(approach):
    """``ridge+lsd`` is both methods' segments; an unknown method is refused by name."""
    from vision.detect import find_segments

    img = approach.image(approach.frames[0])
    ridge = find_segments(img, approach.camera, "ridge")
    lsd = find_segments(img, approach.camera, "lsd")
    both = find_segments(img, approach.camera, "ridge+lsd")
    assert len(ridge) and len(lsd) and len(both) == len(ridge) + len(lsd)
    with pytest.raises(InvalidInputError, match="ridge\\+lsd"):
        find_segments(img, approach.camera, "canny")


def test_edges_in_haze_at_low_resolution_are_not_taken_inward():
    """At 640 px the side stripe's outer flank onto a shoulder nearly as bright is too faint to
    count in haze, and the stripe's bright inner flank was taken instead: 0.6-1 px inward in
    six edges of seven 0.6-1.2 km out (mean -0.75 px); the stripe model now turns the inner
    flank into the stripe's outer side (measured mean -0.21 px, none beyond -0.5)."""
    assert _edge_bias_in_haze(DetectorConfig(inner_flank_stripes=False), 640, 600.0,
                              1200.0).mean() < -0.5
    outward = _edge_bias_in_haze(DetectorConfig(), 640, 600.0, 1200.0)
    assert outward.mean() > -0.35 and np.all(outward > -0.6), outward


def _haze_line_z(config: DetectorConfig, for_filter: bool = True) -> tuple[float, float]:
    """Variance of the tracked edges' offset and angle errors in their own σ (the covariance
    for a filter, ``filter_cov``, or the frame's own), 1.2-2.4 km out in 6 km visibility, from a
    filter-like prior (1280 px camera, every 8th frame, JPEG)."""
    sim = simulate(Scenario(seed=4).replace(render=RENDER_PRESETS["haze"],
                                            approach={"start_distance_m": 2450.0,
                                                      "end_distance_m": 1200.0}))
    tracker = LineTracker(sim.camera, sim.runway, config)
    rng = np.random.default_rng(11)
    offsets, angles = [], []
    for f in sim.frames[::8]:
        truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
        if not truth.in_view:
            continue
        R, p, cov = _prior(f, rng, sim.runway)
        image = cv2.imdecode(cv2.imencode(".jpg", sim.image(f), [cv2.IMWRITE_JPEG_QUALITY, 90])[1],
                             cv2.IMREAD_GRAYSCALE)
        det = tracker.track(image, R, p, cov)
        assert det.found, det.reason
        for name in ("left", "right"):
            line, true = getattr(det.lines, name), getattr(truth.lines, name)
            point, s_angle, s_offset = (line.for_filter() if for_filter else line).local_uncertainty()
            offsets.append(true.distance(point[None])[0] / s_offset)
            angles.append(((line.theta - true.theta + np.pi / 2) % np.pi - np.pi / 2) / s_angle)
    return float(np.var(offsets)), float(np.var(angles))


def test_a_fading_edge_states_its_bias_in_haze():
    """Beyond 1 km in haze the edges fade toward the peak floor, and their points move together
    (neighbouring peaks pull them), which their scatter does not show. In the covariance for a
    filter, without the contrast term (the default) their normalized errors' variance is 1.9
    (offset) and 5.0 (angle) here; with the fitted one 1.2 and 2.4 (measured)."""
    offset, angle = _haze_line_z(DetectorConfig(contrast_offset_px=(0.0, 0.0),
                                                contrast_end_px=(0.0, 0.0)))
    assert offset > 1.5 and angle > 4.0, (offset, angle)
    offset, angle = _haze_line_z(DetectorConfig(contrast_offset_px=(0.4, 0.0),
                                                contrast_end_px=(0.55, 0.0)))
    assert offset < 1.5 and angle < 3.0, (offset, angle)


def test_a_fading_edges_own_covariance_states_its_bias_in_haze():
    """The frame's own covariance has its contrast terms fitted (``frame_contrast_*``) and an
    inner flank's inward drift (``frame_inner_px``: these edges come from it where the outer
    flank fades): on the same hazy edges its normalized errors' variance is 1.7 (offset) and
    1.8 (angle; measured); 8.8 and 5.3 without the inner flank's drift, 16 and 12 without the
    contrast terms, 85 and 32 without either."""
    offset, angle = _haze_line_z(DetectorConfig(), for_filter=False)
    assert offset < 2.0 and angle < 2.5, (offset, angle)
    offset, angle = _haze_line_z(DetectorConfig(frame_contrast_offset_px=(0.0, 0.0, 0.0),
                                                frame_contrast_end_px=(0.0, 0.0, 0.0),
                                                frame_inner_px=(0.0, 0.0)),
                                 for_filter=False)
    assert offset > 40.0 and angle > 20.0, (offset, angle)


@pytest.mark.parametrize("render, flank, inward", [("haze", "inner", (0.3, 0.9)),
                                                    ("clear", "outer", (-0.06, 0.06))])
def test_an_edges_flank_is_the_one_it_was_fitted_from(render, flank, inward):
    """2 km out in haze the edge stripes' outer flanks are too faint to count: both edges are
    fitted from the inner flank (:attr:`LineFit.flank`), and lie inward of the true edges by
    about a stripe's width (0.9 m, 0.5 px there). In clear air the same frame's edges come
    from the outer flank, on the true edges (tracked from the true pose)."""
    from tools.bench_detect import _outward_offsets

    sim, truth, image = _rendered_frame(0, 580, render=RENDER_PRESETS[render])
    f = sim.frames[580]
    det = LineTracker(sim.camera, sim.runway).track(image, f.R_cw, f.position_w,
                                                    np.diag([0.3e-3**2] * 3 + [0.5**2] * 3))
    assert det.found
    for side, outward in zip(("left", "right"), _outward_offsets(det.lines, truth,
                                                                ("left", "right")), strict=True):
        assert det.fits[side].flank == flank, side
        assert inward[0] < -outward < inward[1], (side, outward)


def test_a_lone_inner_flank_modelled_puts_hazy_edges_on_the_true_edges():
    """:attr:`DetectorConfig.lone_inner_flank_model`: 2 km out in haze, where both edges come
    from the inner flank, an inner-flank peak with no outer flank to partner it is turned into
    the stripe's outer side by the stripe model. The edges lie on the true ones (measured
    +0.15 and +0.02 px; 0.56-0.64 px inward by default, the test above), and beyond 1 km the
    hazy edges' offsets are as uncertain as their covariance says (normalized variance 0.68;
    1.9 by default, ``test_a_fading_edge_states_its_bias_in_haze``)."""
    from tools.bench_detect import _outward_offsets

    config = DetectorConfig(lone_inner_flank_model=True)
    sim, truth, image = _rendered_frame(0, 580, render=RENDER_PRESETS["haze"])
    f = sim.frames[580]
    det = LineTracker(sim.camera, sim.runway, config).track(
        image, f.R_cw, f.position_w, np.diag([0.3e-3**2] * 3 + [0.5**2] * 3))
    assert det.found
    for side, outward in zip(("left", "right"), _outward_offsets(det.lines, truth,
                                                                ("left", "right")), strict=True):
        assert det.fits[side].flank == "inner", side
        assert abs(outward) < 0.25, (side, outward)
    offset, _ = _haze_line_z(dataclasses.replace(config, contrast_offset_px=(0.0, 0.0),
                                                 contrast_end_px=(0.0, 0.0)))
    assert 0.5 < offset < 1.2, offset


def test_a_stripe_level_tolerance_takes_the_noise_out_of_hazy_edges():
    """:attr:`DetectorConfig.stripe_level_tolerance_dn`: 1.5-2.5 km out in haze, with the lone
    inner flanks modelled, a faint stripe's model keeps the candidates the noise lifted, and the
    edges lie outward (measured +0.13 px on average); a tolerance of 6 DN below the pavement
    halves that (+0.07 px). Tracked from the true pose, every 8th frame."""
    from tools.bench_detect import _outward_offsets

    sim = simulate(Scenario(seed=0).replace(render=RENDER_PRESETS["haze"],
                                            approach={"start_distance_m": 2600.0}))
    lone = DetectorConfig(lone_inner_flank_model=True)
    bias = {}
    for tolerance in (0.0, 6.0):
        tracker = LineTracker(sim.camera, sim.runway,
                              dataclasses.replace(lone, stripe_level_tolerance_dn=tolerance))
        outward = []
        for f in sim.frames[::8]:
            truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
            if not (1500.0 <= f.position_w[1] - sim.runway.half_length < 2500.0
                    and truth.in_view):
                continue
            det = tracker.track(sim.image(f), f.R_cw, f.position_w,
                                np.diag([0.3e-3**2] * 3 + [0.5**2] * 3))
            assert det.found, det.reason
            outward += _outward_offsets(det.lines, truth, ("left", "right"))
        bias[tolerance] = float(np.mean(outward))
    assert bias[0.0] > 0.1 and -0.03 < bias[6.0] < 0.08, bias


def test_an_unresolved_threshold_bar_keeps_its_nominal_length():
    """An unresolved bar shows its centre and its length times its brightness, not its length:
    searched freely, the length the least residual picks follows the noise and moves the
    boundary with it (on these ideal bars -0.21 to +0.21 px, `bench_detect bars`). Held to the nominal
    length unless another halves the residual, the boundary is within 0.05 px."""
    for length in (0.8, 1.0, 1.3, 1.5, 1.8):
        for blur in (0.7, 0.9, 1.1):
            bias = bar_boundary_errors(DetectorConfig(), length, blur).mean()
            assert abs(bias) < 0.06, (length, blur, bias)
    free = [abs(bar_boundary_errors(DetectorConfig(threshold_width_margin=1.0), length,
                                    0.9).mean()) for length in (1.0, 1.8)]
    assert min(free) > 0.15, free


def test_the_thresholds_dense_profiles_average_out_their_beat_against_the_bars():
    """Profiles as far apart as a threshold bar is wide beat against the bars and their gaps
    and tilt the line; a profile every half pixel (``threshold_spacing_px``) averages the beat
    out. 1 km to 400 m out at 1280x720 (seed 4, not used to choose it), the threshold's angle
    errors have a robust σ of 2.9 mrad (measured; RMS 3.7), 4.9 with a profile every 2 px (RMS
    5.8)."""
    sim = simulate(Scenario(seed=4).replace(approach={"start_distance_m": 1000.0,
                                                      "end_distance_m": 400.0}))
    spread = {}
    for spacing in (0.5, 2.0):
        tracker = LineTracker(sim.camera, sim.runway, DetectorConfig(threshold_spacing_px=spacing))
        rng = np.random.default_rng(2)
        errors = []
        for f in sim.frames[::3]:
            truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
            det = tracker.track(sim.image(f), *_prior(f, rng, sim.runway))
            assert det.found, det.reason
            # a threshold dropped as tilted against the prediction is left out: 4 of 58 frames
            # at 2 px, 1 at 0.5 px, all within 500 m
            if det.lines.threshold is not None:
                errors.append((det.lines.threshold.theta - truth.lines.threshold.theta
                               + np.pi / 2) % np.pi - np.pi / 2)
        assert len(errors) > 50
        spread[spacing] = 1.4826 * np.median(np.abs(errors - np.median(errors)))
    assert spread[0.5] < 3.5e-3 and spread[2.0] > 4.2e-3, spread


def test_an_edge_stripe_the_blur_does_not_resolve_is_placed_on_its_outer_side():
    """On ideal profiles across a runway edge (asphalt, a side stripe of known width, a
    shoulder; 3 DN of noise) a stripe 0.6-0.9 px wide, narrower than the blur resolves, gives
    boundary points within 0.03 px of the true boundary on average and none a pixel off. A
    stripe 0.3 px wide does not (the known limit, docs/BENCHMARKS.md: its crest sinks into the
    noise and the points go outward, a fifth of them a pixel or more at a blur of 0.7 px)."""
    for width in (0.6, 0.9):
        for blur in (0.5, 0.7):
            e = edge_stripe_boundary_errors(DetectorConfig(), width, blur, noise_dn=3.0)
            assert len(e) > 500
            assert abs(np.mean(e)) < 0.03, (width, blur, np.mean(e))
            assert np.mean(np.abs(e) > 1.0) == 0.0, (width, blur)
    thin = edge_stripe_boundary_errors(DetectorConfig(), 0.3, 0.7, noise_dn=3.0)
    assert np.mean(thin) > 0.2 and np.mean(np.abs(thin) > 1.0) > 0.1


def test_the_lower_ridge_levels_track_only_hypotheses_with_a_centreline(monkeypatch):
    """Where only a conclusive runway counts (the lower ridge levels), a hypothesis whose
    centreline stands less than 1 DN above the pavement before it is tracked is not tracked
    (:data:`PRESCREEN_CENTRELINE`): 3.1 km out, where no runway can be acquired, two are
    tracked there instead of five, each with a centreline, and the verdict is the same."""
    import vision.detect.acquisition as acquisition

    sim = simulate(Scenario(seed=0))
    image = sim.image(sim.frames[259])
    current: dict = {}
    best, track = acquisition._best_hypothesis, LineTracker.track

    def spied(ranked, *args, conclusive_only=False, **kwargs):
        current.update(ranked=ranked, lower=conclusive_only)
        return best(ranked, *args, conclusive_only=conclusive_only, **kwargs)

    def recorded(self, img, R_cw, p, *args, **kwargs):
        if current["lower"]:
            ranked = current["ranked"]
            k = int(np.argmin(np.abs(ranked.position_w - p).max(axis=1)))
            centres.append(float(ranked.centreline_dn[k]))
        return track(self, img, R_cw, p, *args, **kwargs)

    monkeypatch.setattr(acquisition, "_best_hypothesis", spied)
    monkeypatch.setattr(LineTracker, "track", recorded)
    results = {}
    for key, share in (("screened", acquisition.PRESCREEN_CENTRELINE), ("unscreened", 0.0)):
        monkeypatch.setattr(acquisition, "PRESCREEN_CENTRELINE", share)
        centres: list[float] = []
        results[key] = (acquire(image, sim.camera, sim.runway).found, list(centres))
    (found, screened), (found_unscreened, unscreened) = results["screened"], results["unscreened"]
    assert not found and not found_unscreened
    assert min(screened) >= 1.0 and len(screened) < len(unscreened), results
    assert sum(c < 0.8 for c in unscreened) >= 2, results


_WARM_UP_CHECK = """
import json, sys
import numpy as np
from numba.core.registry import CPUDispatcher
import vision._position_kernel, vision.detect.profiles
from tools.sim.scenario import Scenario
from tools.sim.simulator import simulate
from vision.detect import LineTracker, acquire
from vision.detect.warmup import warm_up

kernels = {name: f for module in (vision.detect.profiles, vision._position_kernel)
           for name, f in vars(module).items() if isinstance(f, CPUDispatcher)}
sims = [simulate(Scenario(seed=1).replace(render=render, approach=APPROACH)) for render in RENDERS]
warm_up(sims[0].camera, sims[0].runway)
warm = {name: len(f.signatures) for name, f in kernels.items()}
for sim in sims:
    tracker = LineTracker(sim.camera, sim.runway)
    for frame in [f for f in sim.frames if f.visible][::60]:
        image = sim.image(frame)
        acquire(image, sim.camera, sim.runway)
        tracker.track(image, frame.R_cw, frame.position_w, np.diag([1e-6] * 3 + [1.0] * 3))
print(json.dumps({"warm": warm, "used": {name: len(f.signatures) for name, f in kernels.items()}}))
"""


def test_the_warm_up_loads_every_kernel_detection_uses():
    """Workers forked after :func:`vision.detect.warmup.warm_up` inherit its compiled kernels
    (checked in a fresh interpreter, as a new process is): it loads them, and acquisition and
    tracking over approaches in clear air and haze then load none that it did not."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    renders = [RENDER_PRESETS["clear"], RENDER_PRESETS["haze"]]
    code = (_WARM_UP_CHECK.replace("RENDERS", repr(renders))
            .replace("APPROACH", repr({"start_distance_m": 2500.0, "duration_s": 25.0})))
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=600, cwd=Path(__file__).parents[1])
    counts = json.loads(run.stdout.strip().splitlines()[-1])
    assert sum(counts["warm"].values()) >= 5 and counts["warm"] == counts["used"], counts
