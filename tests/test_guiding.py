"""The filter stepped frame by frame (:class:`fusion.guiding.GuidingFilter`) against the filter
run over the whole log (:func:`fusion.pipeline.run_filter`, its compiled loop): the same start and
lines give the same states, one frame after another."""

import numpy as np
import pytest

from fusion.config import FilterConfig
from fusion.errors import FusionError
from fusion.guiding import GuidingFilter
from fusion.initialisation import initialise_from_lines
from fusion.measurements import CameraRig
from fusion.pipeline import run_filter
from tools.sim.scenario import Scenario
from tools.sim.simulator import simulate
from vision.detect import CORRELATED_ERRORS


@pytest.fixture(scope="module")
def approach():
    sim = simulate(Scenario(seed=6).replace(approach={"start_distance_m": 1500.0,
                                                      "duration_s": 8.0}))
    rig = CameraRig(sim.camera, sim.R_cb, sim.lever_arm_b)
    lines = [f.observation.lines if f.observation is not None else None for f in sim.frames]
    return sim, rig, np.array([f.stamp for f in sim.frames]), lines


@pytest.mark.parametrize("correlated", [False, True])
def test_the_guiding_filter_steps_as_the_whole_log_filter_runs(approach, correlated):
    sim, rig, stamps, lines = approach
    sigma, tau = CORRELATED_ERRORS
    config = (FilterConfig(line_bias_sigma=sigma, line_bias_time_s=tau) if correlated
              else FilterConfig(line_bias_sigma=0.0))
    exposure = stamps - config.latency_s
    usable = [None if obs is None else obs.for_filter() for obs in lines]
    initial = initialise_from_lines(exposure, usable, sim.imu, rig, sim.runway, sim.earth,
                                    config.noise(), config.init_window_s)
    batch = run_filter(sim.imu, stamps, lines, rig, sim.runway, sim.earth, config,
                       initial=initial)
    guide = GuidingFilter(sim.imu, exposure, rig, sim.runway, sim.earth, config, initial)
    frames = [k for k in range(len(lines)) if guide.covers(k)]
    assert len(frames) == len(batch.updates.status) > 100
    for j, k in enumerate(frames):
        before = guide.filter.x.copy()
        x, P = guide.prior(k)
        np.testing.assert_array_equal(guide.filter.x, before)  # a prior leaves the filter be
        status = guide.absorb(k, lines[k])
        assert status == batch.updates.status[j], (k, status)
        e = batch.epochs
        np.testing.assert_allclose(guide.filter.x[0:3], e.position_w[j + 1], rtol=0, atol=1e-7)
        np.testing.assert_allclose(guide.filter.x[3:6], e.velocity_w[j + 1], rtol=0, atol=1e-8)
        np.testing.assert_allclose(np.abs(guide.filter.x[6:10] @ e.quaternion[j + 1]), 1.0,
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.sqrt(np.diag(guide.filter.P)[:15]), e.std[j + 1],
                                   rtol=1e-6)
        if status == "accepted":  # the update moved the state from its prior, and narrowed it
            assert np.linalg.norm(guide.filter.x[0:3] - x[0:3]) > 0
            assert np.trace(guide.filter.P[:3, :3]) < np.trace(P[:3, :3])
    with pytest.raises(FusionError, match="not after the last frame absorbed"):
        guide.prior(frames[-1])
