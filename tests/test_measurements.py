"""Measurement matrices against numerical differentiation, and the sign of the position
Jacobians (issue: hardening B1) against finite perturbations of the solver itself."""

from functools import partial

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion.error_state import NominalState, difference, inject
from fusion.measurements import AttitudeFixes, CameraRig, LinePosition, RunwayLineResiduals
from fusion.metrics import truth_at
from fusion.time_offset import extrapolate, with_offset_column
from tools.sim.scenario import Scenario
from tools.sim.simulator import simulate
from vision.camera import Camera
from vision.lines import RunwayLines, fit_line
from vision.pose import lines_from_pose, solve_position
from vision.runway import LINE_CORNERS, Runway
from vision.uncertainty import position_jacobians

#: a ROS imu_link is forward-left-up: camera x right = -y_b, y down = -z_b, z forward = x_b
R_CB_FLU = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
#: a surveyed runway that is a rectangle moved off w (0.3° turned, 2 m right, 0.4 m low): the
#: closed form is exact on it and works in its rectangle frame. A survey that is not a rectangle
#: costs the closed form a model error (metres along-track); the tightly coupled model has none.
_RECTANGLE = np.array([[-22.5, 1500.0, 0.0], [22.5, 1500.0, 0.0], [22.5, -1500.0, 0.0],
                       [-22.5, -1500.0, 0.0]])
SURVEYED = Rotation.from_euler("zx", [0.3, 0.01], degrees=True).apply(_RECTANGLE) + \
    np.array([2.0, 0.0, 0.4])


@pytest.fixture(scope="module")
def geometry():
    """A camera 1,200 m out on a surveyed runway, mounted on an FLU IMU with a lever arm."""
    camera = Camera.from_fov(1280, 720, 60.0)
    runway = Runway.from_corners(SURVEYED)
    rig = CameraRig(camera, R_CB_FLU @ Rotation.from_euler("y", 4.0, degrees=True).as_matrix(),
                    np.array([2.0, 0.3, -0.5]))
    # aircraft: nose toward -y_w, 2° right roll, 3° down, 1° right of the runway heading
    C_bw = (Rotation.from_euler("ZYX", [-90.0 + 1.0, -3.0, 2.0], degrees=True)
            * Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))).as_matrix()  # FRD -> FLU axes
    p = np.array([8.0, 1500.0 + 1200.0, -65.0])
    R_cw, p_cam = rig.R_cb @ C_bw.T, p + C_bw @ rig.lever_arm_b
    ideal = lines_from_pose(camera, runway, R_cw, p_cam)
    # covariances of a fit to points along each segment with σ = 0.5 px (the lines themselves
    # stay exact)
    fitted = {}
    for name, line in ideal.items():
        i, j = LINE_CORNERS[name]
        s = np.linspace(0.0, 1.0, 60)[:, None]
        pts = camera.project(runway.corners_w[i] + s * (runway.corners_w[j] - runway.corners_w[i]),
                             R_cw, p_cam, distort=False)
        fitted[name] = type(line)(line.coeffs, fit_line(pts, 0.5).cov)
    x = np.concatenate([p, [0.0, -70.0, 3.6], Rotation.from_matrix(C_bw).as_quat(), np.zeros(6)])
    return camera, runway, rig, RunwayLines(**fitted), x


def _numerical_H(measurement, x, steps):
    """∂y/∂δx with y = z - h(x ⊞ -δ)... i.e. the innovation's response to the *predicted* state's
    error: y(x_true ⊞ -δ) ≈ H (x_true ⊟ (x_true ⊞ -δ))."""
    cols = []
    for k, h in enumerate(steps):
        d = np.zeros(15)
        d[k] = h
        yp = measurement.compute_matrices(0, NominalState.from_vector(0.0, inject(x, -d))).innovation
        ym = measurement.compute_matrices(0, NominalState.from_vector(0.0, inject(x, d))).innovation
        dp = difference(x, inject(x, -d))[k]
        cols.append((yp - ym) / (2.0 * dp))
    return np.column_stack(cols)


STEPS = [1e-3] * 6 + [1e-6] * 3 + [1e-3] * 6


@pytest.mark.parametrize("model", [LinePosition,
                                   partial(LinePosition, solve="closed-form"),
                                   RunwayLineResiduals])
def test_line_models_H_against_numerical_differentiation(geometry, model):
    _camera, runway, rig, lines, x = geometry
    m = model([0.0], [lines], rig, runway)
    at_truth = m.compute_matrices(0, NominalState.from_vector(0.0, x))
    assert np.abs(at_truth.innovation).max() < 1e-6  # exact lines: zero innovation at the truth
    numerical = _numerical_H(m, x, STEPS)
    np.testing.assert_allclose(at_truth.H, numerical, rtol=1e-4,
                               atol=1e-6 * np.abs(numerical).max())
    assert np.abs(at_truth.H[:, 6:9]).max() > 0.1  # the attitude block is there and not tiny


@pytest.mark.parametrize("model", [LinePosition, RunwayLineResiduals])
def test_edges_only_frames_against_numerical_differentiation(geometry, model):
    """The threshold out of view (issue 7, B4): the edges are still a cross-track and height fix
    (line-position: 2 rows), or four line residuals (lines)."""
    _camera, runway, rig, lines, x = geometry
    edges = RunwayLines(lines.left, lines.right, None)
    m = model([0.0], [edges], rig, runway)
    at_truth = m.compute_matrices(0, NominalState.from_vector(0.0, x))
    assert at_truth.innovation.shape == ((2,) if model is LinePosition else (4,))
    assert np.abs(at_truth.innovation).max() < 1e-6
    numerical = _numerical_H(m, x, STEPS)
    np.testing.assert_allclose(at_truth.H, numerical, rtol=1e-4,
                               atol=1e-6 * np.abs(numerical).max())
    # no information along the runway: the along-track position column vanishes
    along = runway.R_wr[:, 1]
    assert np.abs(at_truth.H[:, 0:3] @ along).max() < 1e-6 * np.abs(at_truth.H[:, 0:3]).max()
    if model is LinePosition:  # the cross-track and height rows of the full fix, not a new one
        full = LinePosition([0.0], [lines], rig, runway).compute_matrices(
            0, NominalState.from_vector(0.0, x))
        P = runway.R_wr[:, [0, 2]].T
        np.testing.assert_allclose(at_truth.H, P @ full.H, atol=1e-9)
        # and the threshold never carried cross-track or height information
        np.testing.assert_allclose(at_truth.R, P @ full.R @ P.T, rtol=1e-6)


def test_attitude_fix_H_against_numerical_differentiation(geometry):
    *_, x = geometry
    m = AttitudeFixes([0.0], [x[6:10]], [np.eye(3) * 1e-6])
    np.testing.assert_allclose(m.compute_matrices(0, NominalState.from_vector(0.0, x)).H,
                               _numerical_H(m, x, STEPS), atol=1e-6)


@pytest.mark.parametrize("anchor", ["threshold", "paper"])
def test_position_jacobian_signs_against_perturbed_solves(geometry, anchor):
    """``J_att`` maps the attitude error of the input to ``p_true - p_solved`` (docs/conventions.md):
    perturb the *given* attitude by ε (C -> exp(ε) C) and re-solve; ``J_lines`` likewise."""
    camera, runway, rig, lines, x = geometry
    C_bw = Rotation.from_quat(x[6:10]).as_matrix()
    R_cw = rig.R_cb @ C_bw.T @ Rotation.from_rotvec([2e-3, -1e-3, 3e-3]).as_matrix().T
    J_lines, J_att = position_jacobians(lines, camera, runway, R_cw, anchor)
    h = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        plus = solve_position(lines, camera, runway, R_cw @ Rotation.from_rotvec(-e).as_matrix(),
                              anchor)
        minus = solve_position(lines, camera, runway, R_cw @ Rotation.from_rotvec(e).as_matrix(),
                               anchor)
        np.testing.assert_allclose(J_att[:, k], (plus - minus) / (2 * h), rtol=1e-5,
                                   atol=1e-6 * np.abs(J_att).max())
    for k, name in enumerate(("left", "right", "threshold")):
        for param, step in ((0, 1e-7), (1, 1e-4)):
            out = []
            for sign in (1.0, -1.0):
                line = getattr(lines, name)
                theta, rho = line.theta + sign * step * (param == 0), line.rho + sign * step * param
                moved = RunwayLines(**{**dict(lines.items()),
                                       name: type(line).from_polar(theta, rho)})
                out.append(solve_position(moved, camera, runway, R_cw, anchor))
            np.testing.assert_allclose(J_lines[:, 2 * k + param], (out[0] - out[1]) / (2 * step),
                                       rtol=1e-5, atol=1e-7 * np.abs(J_lines).max())


def test_a_survey_that_is_not_a_rectangle_costs_only_the_closed_form(geometry):
    """Corners about 1 m off a rectangle: with exact lines at 1,200 m the closed form (which works
    on the best-fit rectangle) is metres off along-track, the linearised line-position and the
    tightly coupled residuals, built on the surveyed corners, are exact."""
    camera, _, rig, _, x = geometry
    irregular = Runway.from_corners([[-22.4, 1500.0, 0.3], [23.1, 1501.2, 0.0],
                                     [22.0, -1499.5, -0.6], [-22.6, -1499.0, 0.4]])
    C_bw = Rotation.from_quat(x[6:10]).as_matrix()
    R_cw, p_cam = rig.R_cb @ C_bw.T, x[0:3] + C_bw @ rig.lever_arm_b
    ideal = lines_from_pose(camera, irregular, R_cw, p_cam)
    lines = RunwayLines(*(type(line)(line.coeffs, np.diag([1e-6, 0.01]))
                          for _, line in ideal.items()))
    state = NominalState.from_vector(0.0, x)

    def innovation(model):
        return model([0.0], [lines], rig, irregular).compute_matrices(0, state).innovation

    closed = innovation(partial(LinePosition, solve="closed-form"))
    assert 10.0 < abs(closed[1]) < 16.0  # measured 12.9 m along-track
    assert np.abs(innovation(LinePosition)).max() < 1e-6
    assert np.abs(innovation(RunwayLineResiduals)).max() < 1e-9


@pytest.mark.parametrize("model", ["lines", "line-position"])
def test_time_offset_column_against_numerical_differentiation(model):
    """``∂h/∂t_d`` of a frame predicted from the state moved by the time offset
    (``fusion.time_offset``) against differences of the model's own innovation over ``t_d``,
    in turbulence (the rate changes within the offset)."""
    sim = simulate(Scenario(seed=2).replace(approach={"start_distance_m": 2000.0}))
    rig = CameraRig(sim.camera, sim.R_cb, sim.lever_arm_b)
    stamps = np.array([f.stamp for f in sim.frames])
    lines = [f.observation.lines if f.observation is not None else None for f in sim.frames]
    cls = RunwayLineResiduals if model == "lines" else LinePosition
    m = cls(stamps, lines, rig, sim.runway)
    k = 100
    p, v, C = truth_at(sim.truth, stamps[k:k + 1])
    x = np.concatenate([p[0], v[0], C[0].as_quat(), np.zeros(6), [0.0]])
    tau = -0.03

    def innovation(t_d):
        moved, _ = extrapolate(x, sim.imu.t, sim.imu.gyro, stamps[k], t_d)
        return m.compute_matrices(k, NominalState.from_vector(stamps[k] + t_d, moved)).innovation

    moved, omega_w = extrapolate(x, sim.imu.t, sim.imu.gyro, stamps[k], tau)
    full = with_offset_column(m.compute_matrices(k, NominalState.from_vector(stamps[k] + tau,
                                                                             moved)),
                              x[3:6], omega_w, tau)
    h = 1e-4
    numerical = -(innovation(tau + h) - innovation(tau - h)) / (2 * h)
    # line-position: its H carries the first-order attitude model of the solve (measured 7 % of
    # the column); lines: exact
    bound = 0.1 if model == "line-position" else 1e-3
    assert np.abs(full.H[:, -1] - numerical).max() <= bound * np.abs(numerical).max()
    assert full.H.shape == (len(full.innovation), 16)


@pytest.mark.parametrize("model", [LinePosition, partial(LinePosition, solve="closed-form"),
                                   RunwayLineResiduals])
@pytest.mark.parametrize("edges_only", [False, True])
def test_line_error_columns_against_moved_lines(geometry, model, edges_only):
    """The correlated-error columns (``MeasurementMatrices.line_errors``, ``fusion.line_bias``):
    each line turned about its reference point by ``s_θ b`` and shifted along its normal by
    ``s_ρ b`` (the error model of ``tools.sim.observer.with_correlated_errors``) moves the
    innovation by ``-H_b b``, and with the state's estimate ``b̂ = b`` the moved lines'
    innovation is the exact lines' (zero)."""
    from fusion.line_bias import N_LINE_BIAS, CorrelatedLineErrors
    from tools.sim.observer import with_correlated_errors

    _camera, runway, rig, lines, x = geometry
    if edges_only:
        lines = RunwayLines(lines.left, lines.right, None)
    # small: a turned line's reference point slides along it, a second-order offset
    b = 0.01 * np.array([0.8, -1.3, 0.5, 2.0, -0.7, 1.1])

    class Fixed:  # a generator whose first draw is b and whose frames share it
        def normal(self, mean, sigma, size):
            return b.copy()

    moved = with_correlated_errors([lines], np.zeros(1), 1.0, 5.0, Fixed())[0]
    errors = CorrelatedLineErrors(1.0, 5.0, start=15)
    state = NominalState.from_vector(0.0, x)
    m0 = model([0.0], [lines], rig, runway).compute_matrices(0, state)
    m1 = model([0.0], [moved], rig, runway).compute_matrices(0, state)
    H_b = errors.with_columns(m1, np.concatenate([x, np.zeros(N_LINE_BIAS)])).H[:, 15:]
    assert H_b.shape == (len(m1.innovation), N_LINE_BIAS)
    np.testing.assert_allclose(m1.innovation - m0.innovation, H_b @ b, rtol=3e-3,
                               atol=1e-6 * np.abs(m1.innovation).max())
    corrected = errors.with_columns(m1, np.concatenate([x, b])).innovation
    assert np.abs(corrected).max() < 3e-3 * np.abs(m1.innovation).max()
    if edges_only:  # no threshold: its two states are not measured
        assert np.all(H_b[:, 4:] == 0.0)
