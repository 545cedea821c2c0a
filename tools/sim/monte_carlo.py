"""Monte Carlo designs over simulated approaches.

A filter's NEES averaged over ``N`` runs is read against the χ² interval of ``3N`` degrees of
freedom, which assumes every run's errors are independent draws. On an approach the attitude and
position errors late in a run are dominated by a handful of constants drawn once per run, the
turn-on biases (the z gyro's above all: heading is observed only through the lateral position in
the paper's design). With plain draws, 20 runs see those constants' spread only to within
``±√(2/20)`` ≈ ±32 % (1σ), and one unlucky seed set decides the test: the z-gyro turn-on draws
of seeds 0-19 have a variance of 1.94 σ² (a χ²₂₀ tail of 0.7 %), which alone put the paper's
design outside its interval.

:func:`stratified_scenarios` keeps each run's marginal distribution (so the expected NEES is
unchanged and the χ² interval still applies, now conservatively) but stratifies the six turn-on
biases over the runs by Latin hypercube sampling (McKay, Beckman & Conover 1979; scipy's
``qmc.LatinHypercube``): every run's bias on an axis falls in its own 1/N quantile slice of the
normal. Every other draw of run ``k`` (noise, bias instability, pixel noise) comes from its seed
as before.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import norm, qmc

from tools.sim.scenario import Scenario


def stratified_turn_on_sigmas(runs: int, seed: int = 0) -> np.ndarray:
    """(runs, 6) turn-on biases in σ of the grade (gyro x y z, accel x y z), Latin hypercube."""
    if runs < 1:
        raise ValueError(f"a Monte Carlo needs at least one run, got {runs}")
    u = qmc.LatinHypercube(d=6, seed=np.random.default_rng([seed, 61])).random(runs)
    return norm.ppf(u)


def stratified_scenarios(base: Scenario, runs: int, design_seed: int = 0) -> list[Scenario]:
    """``runs`` copies of ``base`` with seeds 0..runs-1 and stratified turn-on biases."""
    sigmas = stratified_turn_on_sigmas(runs, design_seed)
    return [base.replace(seed=k, imu={"gyro_turn_on_sigmas": tuple(map(float, s[:3])),
                                      "accel_turn_on_sigmas": tuple(map(float, s[3:]))})
            for k, s in enumerate(sigmas)]
