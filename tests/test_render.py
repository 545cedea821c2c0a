"""The renderer: exact runway geometry in the image, through the lens, reproducibly."""

import cv2
import numpy as np
import pytest

from tools.sim.render import Renderer, designation, frame_truth
from tools.sim.scenario import RENDER_PRESETS, ConfigError, Scenario, scenario_from_dict
from tools.sim.simulator import simulate

#: a flat runway on grass: no markings, shoulders, stopway, texture, haze or noise, so that every
#: runway boundary is one step edge whose 50 % crossing is the boundary itself
_BARE = RENDER_PRESETS["plain"] | {"visibility_m": 0.0, "read_noise_dn": 0.0,
                                   "shot_noise_gain": 0.0, "shoulder_width_m": 0.0,
                                   "stopway_m": 0.0}
_SMALL = {"width": 640, "height": 360}


def _crossings(img, a, b, outward, fractions, half=4.0):
    """Sub-pixel 50 % crossings of the step across segment a-b (pixels), one per fraction."""
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    if n @ outward < 0:
        n = -n
    t = np.arange(-half, half + 1e-9, 0.05)
    out = []
    for s in fractions:
        pts = (a + s * (b - a) + t[:, None] * n).astype(np.float32)
        prof = cv2.remap(img, pts[:, :1], pts[:, 1:], cv2.INTER_LINEAR)[:, 0]
        mid = 0.5 * (prof[0] + prof[-1])
        i = np.flatnonzero(np.diff(np.sign(prof - mid)) != 0)
        assert len(i) == 1, "one step edge expected"
        i = i[0]
        out.append(a + s * (b - a) + (t[i] + (mid - prof[i]) / (prof[i + 1] - prof[i]) * 0.05) * n)
    return np.array(out)


@pytest.fixture(scope="module")
def bare():
    return simulate(Scenario(seed=2).replace(render=_BARE, camera=_SMALL,
                                              approach={"start_distance_m": 1500.0,
                                                        "end_distance_m": 300.0}),
                    observe_frames=False)


@pytest.mark.parametrize("k", [0, 150, 300])
def test_runway_edges_land_on_the_true_lines(bare, k):
    """Supersampled pavement: the rendered boundaries are the surveyed lines to 0.15 px (0.05 typical)
    (OpenCV's anti-aliased fill alone puts them 0.65 px out; at 4x without the shrink, 0.16)."""
    f = bare.frames[k]
    img = bare.renderer.render(f.R_cw, f.position_w).astype(np.float32)
    truth = frame_truth(bare.camera, bare.runway, f.R_cw, f.position_w)
    c = truth.corners_ideal
    for name, (i, j, inside) in {"left": (0, 3, 1), "right": (1, 2, 0), "threshold": (0, 1, 3)}.items():
        fractions = np.linspace(0.15, 0.5 if name != "threshold" else 0.85, 9)
        pts = _crossings(img, c[i], c[j], c[i] - c[inside], fractions,
                         half=1.5 if name == "threshold" else 4.0)
        dist = getattr(truth.lines, name).distance(pts)
        assert abs(np.median(dist)) < 0.15 and np.max(np.abs(dist)) < 0.2, (name, dist)


def test_distorted_lens_bends_the_edges_as_the_camera_model_does():
    """Through barrel distortion the edges are curves in the raw image; undistorted with the
    camera model they are the true straight lines again (the remap goes the right way)."""
    sim = simulate(Scenario(seed=2).replace(render=_BARE, camera=_SMALL | {
        "distortion": (-0.25, 0.08, 0.0, 0.0, 0.0), "mount_yaw_deg": 8.0},
        approach={"start_distance_m": 700.0, "end_distance_m": 300.0}), observe_frames=False)
    f = sim.frames[0]
    img = sim.renderer.render(f.R_cw, f.position_w).astype(np.float32)
    truth = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w)
    raw = truth.corners_raw
    # crossings on short chords of the raw curve, then undistorted
    pts = []
    for s in np.linspace(0.1, 0.4, 7):
        a = raw[0] + s * (raw[3] - raw[0])
        b = raw[0] + (s + 0.02) * (raw[3] - raw[0])
        pts.append(_crossings(img, a, b, raw[0] - raw[1], [0.5], half=3.0)[0])
    dist = truth.lines.left.distance(sim.camera.undistort(np.array(pts)))
    straight = truth.lines.left.distance(np.array(pts))  # the raw points are not on the line
    assert np.max(np.abs(dist)) < 0.25 and abs(np.median(dist)) < 0.1
    assert np.max(np.abs(straight)) > 1.0


@pytest.mark.parametrize("distance", [1000.0, 2500.0])
def test_thin_markings_are_drawn_as_a_finer_supersampling_draws_them(distance, monkeypatch):
    """The pavement and its markings (the edge stripes narrowing to a fifth of a pixel at the far
    end) drawn at the renderer's supersampling against 32 times: the same image to a few DN.
    At the former fixed factor of 4 the stripes' far part was drawn inside out."""
    import tools.sim.render as render

    scenario = Scenario(seed=2).replace(
        camera=_SMALL, render=_BARE | {"markings": True},
        approach={"start_distance_m": distance, "duration_s": 0.2})
    sim = simulate(scenario, observe_frames=False)
    f = sim.frames[0]
    image = sim.renderer.render(f.R_cw, f.position_w).astype(float)
    monkeypatch.setattr(render, "_supersampling", lambda area_px, thinnest_px: 32)
    reference = sim.renderer.render(f.R_cw, f.position_w).astype(float)
    c = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w).corners_raw
    x0, y0 = np.floor(c.min(axis=0)).astype(int) - 2
    x1, y1 = np.ceil(c.max(axis=0)).astype(int) + 3
    error = np.abs(image - reference)[y0:y1, x0:x1]
    # 12 and 7 DN at most, 0.20 and 0.24 DN on average now; 55-69 DN and 3.2-4.1 DN at the
    # former factor of 4
    assert error.max() < 15.0 and error.mean() < 0.4, (error.max(), error.mean())


@pytest.mark.parametrize("distortion", [None, (-0.25, 0.08, 0.0, 0.0, 0.0)])
def test_vignetting_falls_off_with_the_raw_pixel_radius(distortion):
    """The gain is 1 - vignetting * r² with r the raw pixel's distance from the principal point
    (relative to the corner's): rendered with and without it, the images' ratio is that gain,
    through a distorted lens too (where the canvas pixel is not the raw one)."""
    camera = _SMALL | ({"distortion": distortion} if distortion else {})
    base = Scenario(seed=2).replace(camera=camera, approach={"start_distance_m": 900.0,
                                                             "duration_s": 0.5})
    images = []
    for vignetting in (0.0, 0.25):
        sim = simulate(base.replace(render=_BARE | {"vignetting": vignetting}),
                       observe_frames=False)
        f = sim.frames[0]
        images.append(sim.renderer.render(f.R_cw, f.position_w).astype(float))
    cam = sim.camera
    block = 8  # block means: the uint8 rounding of either image averages out
    h, w = cam.height // block * block, cam.width // block * block
    ratio = (images[1][:h, :w].reshape(h // block, block, -1, block).mean(axis=(1, 3))
             / images[0][:h, :w].reshape(h // block, block, -1, block).mean(axis=(1, 3)))
    v, u = np.mgrid[0:h // block, 0:w // block] * block + (block - 1) / 2
    r2 = ((u - cam.cx) ** 2 + (v - cam.cy) ** 2) / (cam.cx**2 + cam.cy**2)
    np.testing.assert_allclose(ratio, 1.0 - 0.25 * r2, atol=0.006)


def test_images_are_reproducible_and_noise_is_per_frame(bare):
    sim = simulate(Scenario(seed=2).replace(camera=_SMALL, approach={"duration_s": 1.0}),
                   observe_frames=False)
    again = simulate(Scenario(seed=2).replace(camera=_SMALL, approach={"duration_s": 1.0}),
                     observe_frames=False)
    a, b = sim.image(sim.frames[3]), again.image(again.frames[3])
    np.testing.assert_array_equal(a, b)
    clean = sim.renderer.render(sim.frames[3].R_cw, sim.frames[3].position_w)
    noise = a.astype(float) - clean
    # read noise 1.5 DN and shot noise 0.05 DN per DN: σ about 2.9 DN at grey 130
    assert 2.0 < noise.std() < 4.0
    other = sim.image(sim.frames[3], rng=np.random.default_rng(99))
    assert np.abs(other.astype(float) - a).mean() > 1.0


def test_haze_fades_the_far_runway_toward_the_sky():
    base = Scenario(seed=2).replace(camera=_SMALL, approach={"start_distance_m": 2500.0,
                                                            "duration_s": 0.5})
    contrast = []
    for vis in (0.0, 3000.0):
        sim = simulate(base.replace(render=_BARE | {"visibility_m": vis}), observe_frames=False)
        f = sim.frames[0]
        img = sim.renderer.render(f.R_cw, f.position_w).astype(float)
        c = frame_truth(sim.camera, sim.runway, f.R_cw, f.position_w).corners_ideal
        inside = img[int(c[:, 1].mean()), int(c[:, 0].mean())]
        outside = img[int(c[:, 1].mean()), int(c[:, 0].max()) + 15]
        contrast.append(abs(outside - inside))
    # Koschmieder: exp(-3.912 * 2.6 km / 3 km) = 0.034 of the contrast left
    assert contrast[1] < 0.1 * contrast[0]


def test_render_config_is_validated():
    with pytest.raises(ConfigError, match=r"render\.glare"):
        Scenario().replace(render={"glare": 2.0})
    with pytest.raises(ConfigError, match="unknown key"):
        scenario_from_dict({"render": {"fog": 1}})
    with pytest.raises(ConfigError, match="visibility_m"):
        scenario_from_dict({"render": {"visibility_m": 50.0}})


def test_designation_from_heading():
    assert designation(87.0) == "09" and designation(354.0) == "35" and designation(2.0) == "36"


def test_renderer_refuses_a_non_finite_pose(bare):
    r = Renderer(bare.camera, bare.runway)
    with pytest.raises(ValueError, match="finite"):
        r.render(np.eye(3), [0.0, np.nan, -100.0])


def test_opencv_antialiased_fill_grows_polygons_as_the_renderer_assumes():
    """The renderer shrinks each pavement polygon by OpenCV's anti-aliased growth
    (``_AA_GROWTH``): measured here as the area a filled rectangle gains per unit of perimeter,
    over orientations, so that an OpenCV whose fill changes fails this test, not the edges."""
    import cv2

    from tools.sim.render import _AA_GROWTH

    rng = np.random.default_rng(0)
    growth = []
    for angle in np.radians([0, 10, 20, 30, 45, 60, 80]):
        c, s = np.cos(angle), np.sin(angle)
        corners = np.array([[-50, -30], [50, -30], [50, 30], [-50, 30]]) @ np.array([[c, s], [-s, c]])
        img = np.zeros((300, 300), np.uint8)
        pts = np.round((corners + 150 + rng.uniform(0, 1, 2)) * 16).astype(np.int32)
        cv2.fillPoly(img, [pts], 200, cv2.LINE_AA, 4)
        growth.append((img.astype(float).sum() / 200 - 6000) / 320)
    assert abs(np.mean(growth) - _AA_GROWTH) < 0.05 and np.ptp(growth) < 0.3, growth


def test_a_far_frame_whose_ground_texture_starts_below_the_image_renders():
    """At 640x360 the haze's coarse grid (8 px) has a row below the image's last; 5.3 km out
    (seed 1, frame 48) the ground's texture shows first in that row, and the texture's warp was
    asked for no rows at all (an OpenCV assertion). Such a frame renders, without texture."""
    sim = simulate(Scenario(seed=1).replace(camera=_SMALL), observe_frames=False)
    img = sim.image(sim.frames[48])
    assert img.shape == (360, 640) and np.all(np.isfinite(img.astype(float)))
