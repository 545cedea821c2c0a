"""Camera images of an airport on approach: exact ground-plane perspective through the lens.

The scene is flat: the runway with its markings (ICAO Annex 14 layout: threshold piano keys,
designation, centreline dashes, edge stripes, touchdown-zone and aiming-point bars, tyre marks), a
stopway before the threshold, paved shoulders, a parallel taxiway with connectors and an apron,
fields and roads around the airport (one road parallel to the runway), sky and horizon. Every
surface is a polygon on the ground, clipped at a near plane in 3-D and filled in the
*undistorted* image, where perspective keeps straight lines straight; the lens distortion is one
fixed :func:`cv2.remap` from the raw pixels to the undistorted canvas (a per-camera map). Then come
the effects a camera adds: a ground detail texture fading with the pixel footprint (no
shimmering in the distance), Koschmieder haze with the ground range, glow and veiling glare from
a low sun, motion blur over the exposure, vignetting, shot and read noise. JPEG is the log
writer's business (``RenderConfig.jpeg_quality``).

The runway's lines are the boundaries of the paved runway: the outer boundaries of the edge
stripes and the start of the threshold markings, which is where the surveyed corners are; so the
lines of :func:`frame_truth` are what a detector must find. Markings follow the surveyed corners
(bilinear in the four corners), so a surveyed, non-rectangular runway is drawn as surveyed.

Frames: ``R_cw = C_w^c`` and ``position_w`` (camera centre in ``w``), as everywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from tools.sim.scenario import RenderConfig
from vision.camera import Camera
from vision.lines import RunwayLines
from vision.pose import lines_from_pose
from vision.runway import THRESHOLD_STRIPE_LENGTH_M, Runway, threshold_stripes

_SHIFT = 4  # fillPoly sub-pixel bits: vertices at 1/16 px
_NEAR_M = 1.0  # near clipping plane, metres in front of the camera
_LOW_RES = 8  # haze, sky and glow are smooth: computed on a grid 8x coarser, then resized
_SKY_HORIZON, _SKY_ZENITH = 208.0, 150.0
_ASPHALT, _SHOULDER, _STOPWAY, _PAINT, _GRASS = 82, 112, 66, 226, 104
_TEXEL_M = 0.5  # detail texture resolution on the ground
_AA_GROWTH = 0.65  # px by which cv2.fillPoly(LINE_AA) grows a polygon (measured, see tests)
_SUPERSAMPLED_PX = 3_200_000  # the pavement's supersampled canvas at most (_supersampling)
_MAX_SUPERSAMPLING = 16
_THINNEST_M = 0.9  # the narrowest marking: edge stripes and centreline (Annex 14)
# 7-segment digits: segments as (x0, y0, x1, y1) in a cell 0.6 wide, 1 tall (y up)
_SEGMENTS = {"a": (0.0, 0.88, 0.6, 1.0), "b": (0.48, 0.5, 0.6, 1.0), "c": (0.48, 0.0, 0.6, 0.5),
             "d": (0.0, 0.0, 0.6, 0.12), "e": (0.0, 0.0, 0.12, 0.5), "f": (0.0, 0.5, 0.12, 1.0),
             "g": (0.0, 0.44, 0.6, 0.56)}
_DIGITS = {"0": "abcdef", "1": "bc", "2": "abged", "3": "abgcd", "4": "fgbc", "5": "afgcd",
           "6": "afgedc", "7": "abc", "8": "abcdefg", "9": "abcdfg", "L": "fed", "R": "abcefg",
           "C": "adef"}


@dataclass(frozen=True)
class FrameTruth:
    """The runway in one image: corners (4, 2) in raw and undistorted pixels (NaN behind the
    camera, order of :data:`vision.runway.CORNER_NAMES`), the undistorted lines (far end
    included; None when a threshold corner is behind the camera) and whether the whole runway
    triangle is in the image."""

    corners_raw: NDArray[np.float64]
    corners_ideal: NDArray[np.float64]
    lines: RunwayLines | None
    in_view: bool


def frame_truth(camera: Camera, runway: Runway, R_cw: NDArray, position_w: NDArray) -> FrameTruth:
    raw = camera.project(runway.corners_w, R_cw, position_w, distort=True)
    ideal = camera.project(runway.corners_w, R_cw, position_w, distort=False)
    lines = (lines_from_pose(camera, runway, R_cw, position_w)
             if np.all(np.isfinite(ideal[:2])) else None)
    inside = ((raw[:, 0] >= 0) & (raw[:, 0] <= camera.width - 1) & (raw[:, 1] >= 0)
              & (raw[:, 1] <= camera.height - 1))
    return FrameTruth(raw, ideal, lines, bool(np.all(np.isfinite(raw)) and inside[:2].all()
                                              and np.isfinite(raw[2:]).all()))


def designation(heading_deg: float) -> str:
    """Runway designation from the magnetic (here: true) landing heading: 87° -> "09"."""
    number = round((heading_deg % 360.0) / 10.0) % 36
    return f"{number if number else 36:02d}"


class _SurfaceMap:
    """Runway coordinates (x across from the centreline, s past the threshold, metres) to ``w``:
    bilinear in the surveyed corners, extrapolated outside the runway; exact for a rectangle."""

    def __init__(self, runway: Runway) -> None:
        self.c = runway.corners_w
        self.half_width, self.length = runway.half_width, 2.0 * runway.half_length

    def __call__(self, x: NDArray, s: NDArray) -> NDArray[np.float64]:
        u = (np.asarray(x) + self.half_width) / (2.0 * self.half_width)
        v = np.asarray(s) / self.length
        c = self.c
        return (((1 - u) * (1 - v))[..., None] * c[0] + (u * (1 - v))[..., None] * c[1]
                + (u * v)[..., None] * c[2] + ((1 - u) * v)[..., None] * c[3])


def _box(x0: float, x1: float, s0: float, s1: float) -> NDArray[np.float64]:
    return np.array([[x0, s0], [x1, s0], [x1, s1], [x0, s1]])


class AirportScene:
    """The airport and its surroundings as layers of ground polygons ``(n, 4, 3)`` in ``w``,
    drawn in order, one grey level per layer."""

    def __init__(self, runway: Runway, config: RenderConfig, rng: np.random.Generator,
                 designation_text: str = "09") -> None:
        self.config = config
        self.map = _SurfaceMap(runway)
        self.l, self.length = runway.half_width, 2.0 * runway.half_length
        self.layers: list[tuple[float, NDArray[np.float64]]] = []
        if config.textures:
            self._terrain(rng)
        self._airport(rng)
        if config.markings:
            self._markings(designation_text)
        if config.textures:
            self._tyre_marks(rng)
        self.levels = [level for level, _ in self.layers]
        self.polygons = np.concatenate([polys for _, polys in self.layers])
        self.layer_of = np.concatenate([np.full(len(polys), k) for k, (_, polys)
                                        in enumerate(self.layers)])

    def _add(self, level: float, boxes_xs: list[NDArray]) -> None:
        if boxes_xs:
            xs = np.stack(boxes_xs)
            self.layers.append((float(level), self.map(xs[..., 0], xs[..., 1])))

    def _terrain(self, rng: np.random.Generator) -> None:
        """Fields on a jittered, rotated grid within 8 km of the runway, and roads."""
        l, length, cfg = self.l, self.length, self.config
        extent, cell = 8000.0, 380.0
        angle = rng.uniform(-0.5, 0.5)
        c, s_ = math.cos(angle), math.sin(angle)
        n = int(2 * extent / cell)
        levels: dict[int, list[NDArray]] = {}
        x_lo = -l - 250.0 + min(cfg.parallel_road_offset_m, 0.0)
        x_hi = l + 250.0 + max(cfg.taxiway_offset_m, 0.0) + 300.0
        for i in range(n):
            for j in range(n):
                u0, v0 = -extent + i * cell, -extent + j * cell + length / 2
                w, h = cell * rng.uniform(0.8, 1.0), cell * rng.uniform(0.6, 1.0)
                corners = np.array([[u0, v0], [u0 + w, v0], [u0 + w, v0 + h], [u0, v0 + h]])
                centre = corners.mean(axis=0)
                xs = (corners - centre) @ np.array([[c, s_], [-s_, c]]) + centre
                if (xs[:, 0].max() > x_lo and xs[:, 0].min() < x_hi and xs[:, 1].max() > -600
                        and xs[:, 1].min() < length + 600):
                    continue  # the airfield's grass
                levels.setdefault(int(rng.integers(0, 10)), []).append(xs)
        for k, boxes in sorted(levels.items()):
            self._add(72 + 9 * k, boxes)
        roads = []
        for _ in range(5):
            theta, offset = rng.uniform(0, np.pi), rng.uniform(-4000, 4000)
            d = np.array([math.cos(theta), math.sin(theta)])
            normal = np.array([-d[1], d[0]])
            centre = np.array([0.0, length / 2]) + offset * normal
            if abs(offset) < 1500:
                continue  # not across the airport
            a, b = centre - 9000 * d, centre + 9000 * d
            roads.append(np.array([a - 4 * normal, b - 4 * normal, b + 4 * normal, a + 4 * normal]))
        if cfg.parallel_road_offset_m:
            x = cfg.parallel_road_offset_m
            roads.append(_box(x - 4.0, x + 4.0, -6000.0, length + 6000.0))
        self._add(128, roads)

    def _airport(self, rng: np.random.Generator) -> None:
        l, length, cfg = self.l, self.length, self.config
        self._add(_GRASS, [_box(-l - 250 + min(cfg.parallel_road_offset_m, 0.0) * 0.5,
                                l + 250 + max(cfg.taxiway_offset_m, 0.0) + 250, -500, length + 500)])
        if cfg.taxiway_offset_m:
            off, half = cfg.taxiway_offset_m, cfg.taxiway_width_m / 2
            side = math.copysign(1.0, off)
            apron_x = off + side * (half + 40)
            aprons = [_box(min(apron_x, apron_x + side * 220), max(apron_x, apron_x + side * 220),
                           0.3 * length, 0.6 * length)]
            self._add(150, aprons)
            buildings: dict[int, list[NDArray]] = {}
            for k in range(8):
                x0 = apron_x + side * (240 + rng.uniform(0, 60))
                s0 = 0.3 * length + k * 0.3 * length / 8
                b = _box(min(x0, x0 + side * rng.uniform(30, 80)),
                         max(x0, x0 + side * rng.uniform(30, 80)), s0, s0 + rng.uniform(20, 0.03 * length))
                buildings.setdefault(int(rng.integers(0, 4)), []).append(b)
            for k, boxes in sorted(buildings.items()):
                self._add(60 + 50 * k, boxes)
            edge = l + cfg.shoulder_width_m
            near = off - side * half
            connectors = [_box(min(side * edge, near), max(side * edge, near), s0, s0 + cfg.taxiway_width_m)
                          for s0 in (-cfg.taxiway_width_m, 0.45 * length, 0.7 * length,
                                     length - cfg.taxiway_width_m)]
            self._add(90, [*connectors, _box(off - half, off + half, -cfg.taxiway_width_m - 60,
                                             length + 60)])
            self._add(165, [_box(off - 0.15, off + 0.15, -cfg.taxiway_width_m - 60, length + 60)])
        sw = cfg.shoulder_width_m
        self.pavement_start = len(self.layers)  # from here on: supersampled (Renderer._draw_pavement)
        if sw > 0:
            self._add(_SHOULDER, [_box(-l - sw, -l, -cfg.stopway_m, length),
                                  _box(l, l + sw, -cfg.stopway_m, length)])
        if cfg.stopway_m > 0:
            self._add(_STOPWAY, [_box(-l, l, -cfg.stopway_m, 0.0)])
        self._add(_ASPHALT, [_box(-l, l, 0.0, length)])
        if cfg.markings and cfg.stopway_m > 15:  # chevrons on the stopway, pointing to the threshold
            chevrons = []
            for s0 in np.arange(-cfg.stopway_m + 5, -5, 15.0):
                for sign in (-1.0, 1.0):
                    a, b = np.array([0.0, s0 + 6]), np.array([sign * (l - 1), s0])
                    n = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a) * 0.9
                    chevrons.append(np.array([a - n, b - n, b + n, a + n]))
            self._add(150, chevrons)

    def _markings(self, designation_text: str) -> None:
        l, length = self.l, self.length
        paint: list[NDArray] = [_box(-l, -l + 0.9, 0.0, length), _box(l - 0.9, l, 0.0, length)]
        # threshold piano keys (Annex 14): from the threshold, to within 3 m of the edges
        paint += [_box(a - l, b - l, 0.0, THRESHOLD_STRIPE_LENGTH_M)
                  for a, b in threshold_stripes(2 * l)]
        # designation: 9 m digits 12 m past the keys
        cell_w, cell_h, s0 = 5.4, 9.0, 42.0
        text = designation_text[:3]
        total = len(text) * cell_w + (len(text) - 1) * 1.8
        for i, ch in enumerate(text):
            x0 = -total / 2 + i * (cell_w + 1.8)
            for seg in _DIGITS.get(ch, ""):
                a, b, c, d = _SEGMENTS[seg]
                paint.append(_box(x0 + a / 0.6 * cell_w, x0 + c / 0.6 * cell_w,
                                  s0 + b * cell_h, s0 + d * cell_h))
        # centreline: 30 m dashes, 20 m gaps
        paint += [_box(-0.45, 0.45, s, s + 30.0) for s in np.arange(60.0, length - 60.0, 50.0)]
        # aiming point (300 m) and touchdown zone (pairs of 3, 3, 2, 2, 1, 1 bars)
        for sign in (-1.0, 1.0):
            paint.append(_box(*sorted((sign * 9.0, sign * 15.0)), 300.0, 345.0))
            for s, bars in ((150, 3), (450, 2), (600, 2), (750, 1), (900, 1)):
                if s + 22.5 > length / 2:
                    continue
                for k in range(bars):
                    x = sign * (9.0 + k * 3.3)
                    paint.append(_box(*sorted((x, x + sign * 1.8)), s, s + 22.5))
        self._add(_PAINT, paint)

    def _tyre_marks(self, rng: np.random.Generator) -> None:
        marks = []
        for _ in range(60):
            x = rng.choice([-1.0, 1.0]) * rng.uniform(2.5, 5.5)
            s = rng.uniform(280.0, min(800.0, 0.4 * self.length))
            w, ln = rng.uniform(0.4, 1.2), rng.uniform(10, 60)
            marks.append(_box(x - w / 2, x + w / 2, s, s + ln))
        self._add(_ASPHALT - 22, marks)


def _clip_near(poly_c: NDArray, near: float) -> NDArray:
    """Sutherland-Hodgman against the plane z = near, camera frame."""
    out = []
    n = len(poly_c)
    for i in range(n):
        a, b = poly_c[i], poly_c[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


def _detail_texture(rng: np.random.Generator, size: int = 512) -> NDArray[np.float32]:
    """Tileable noise with energy from 1 m to 60 m, unit σ: octaves of white noise, each blurred
    periodically (in the Fourier domain, so that the tile wraps without a seam)."""
    f = np.fft.fftfreq(size)
    f2 = f[:, None] ** 2 + f[None, :] ** 2
    out = np.zeros((size, size))
    for sigma, weight in ((1.0, 0.5), (3.0, 0.7), (12.0, 1.0), (40.0, 1.0)):
        spectrum = np.fft.fft2(rng.standard_normal((size, size)))
        layer = np.fft.ifft2(spectrum * np.exp(-2.0 * (np.pi * sigma) ** 2 * f2)).real
        out += weight * layer / layer.std()
    return (out / out.std()).astype(np.float32)


class Renderer:
    """Renders grey 8-bit camera images of ``runway`` with ``camera`` (raw, distorted pixels)."""

    def __init__(self, camera: Camera, runway: Runway, config: RenderConfig | None = None,
                 seed: int = 0, designation_text: str = "09") -> None:
        self.camera, self.runway = camera, runway
        self.config = config if config is not None else RenderConfig()
        rng = np.random.default_rng([seed, 91])
        self.seed = seed
        self._bank: NDArray[np.float32] | None = None
        self._buffers: dict[str, NDArray[np.float32]] = {}
        self.scene = AirportScene(runway, self.config, rng, designation_text)
        self.texture = _detail_texture(rng)
        self._setup_canvas()
        self._vignette_low = self._vignette_on_grid()

    def _setup_canvas(self) -> None:
        """The undistorted canvas every raw pixel maps into, and that map (None: no distortion)."""
        cam = self.camera
        if not cam.is_distorted:
            self.offset = np.zeros(2)
            self.canvas_size = (cam.width, cam.height)
            self.map_x = self.map_y = None
            return
        yy, xx = np.mgrid[0:cam.height, 0:cam.width]
        ideal = cam.undistort(np.column_stack([xx.ravel(), yy.ravel()]).astype(float))
        lo = np.floor(np.maximum(ideal.min(axis=0), [-cam.width / 2, -cam.height / 2])) - 2
        hi = np.ceil(np.minimum(ideal.max(axis=0), [1.5 * cam.width, 1.5 * cam.height])) + 2
        self.offset = lo
        self.canvas_size = (int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1)
        self.map_x = (ideal[:, 0] - lo[0]).reshape(cam.height, cam.width).astype(np.float32)
        self.map_y = (ideal[:, 1] - lo[1]).reshape(cam.height, cam.width).astype(np.float32)

    def _low_res_shape(self) -> tuple[int, int]:
        """``(rows, columns)`` of the coarse grid the smooth fields are computed on."""
        w, h = self.canvas_size
        return h // _LOW_RES + 2, w // _LOW_RES + 2

    def _low_res_grid(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Canvas pixel coordinates ``(x, y)`` at which the haze, sky and glow fields are
        computed: multiples of ``_LOW_RES``. (cv2.resize stretches the grid's pixel centres
        over the canvas, so a field lands up to 2 ``_LOW_RES`` from where it was computed at
        the far side; the fields are smooth, and docs/BENCHMARKS.md says why it stays.)"""
        gh, gw = self._low_res_shape()
        gy, gx = np.mgrid[0:gh, 0:gw].astype(float) * _LOW_RES
        return gx, gy

    def _resized_grid(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Canvas pixel coordinates ``(x, y)`` where :func:`cv2.resize` puts the coarse grid's
        pixels when it stretches the grid over the canvas (pixel centres aligned)."""
        w, h = self.canvas_size
        gh, gw = self._low_res_shape()
        return np.meshgrid((np.arange(gw) + 0.5) * (w / gw) - 0.5, (np.arange(gh) + 0.5) * (h / gh) - 0.5)

    def _vignette_on_grid(self) -> NDArray[np.float64]:
        """The vignetting gain, a function of the raw pixel, at the coarse grid's canvas points.

        It is smooth, so it rides on the coarse haze fields instead of costing a full-resolution
        multiply; through a distorted lens each canvas point is first mapped to its raw pixel."""
        cam = self.camera
        gx, gy = self._resized_grid()
        ideal = np.column_stack([gx.ravel(), gy.ravel()]) + self.offset
        raw = cam.project_camera(np.column_stack([(ideal[:, 0] - cam.cx) / cam.fx,
                                                  (ideal[:, 1] - cam.cy) / cam.fy,
                                                  np.ones(len(ideal))]))
        r2 = ((raw[:, 0] - cam.cx) ** 2 + (raw[:, 1] - cam.cy) ** 2) / (cam.cx**2 + cam.cy**2)
        gain = np.clip(1.0 - self.config.vignetting * np.nan_to_num(r2, nan=1.0), 0.0, 1.0)
        return gain.reshape(gx.shape)

    @property
    def K_canvas(self) -> NDArray[np.float64]:
        K = self.camera.K.copy()
        K[0, 2] -= self.offset[0]
        K[1, 2] -= self.offset[1]
        return K

    def render(self, R_cw: NDArray, position_w: NDArray, rng: np.random.Generator | None = None,
               R_cw_end: NDArray | None = None, position_w_end: NDArray | None = None
               ) -> NDArray[np.uint8]:
        """The raw (distorted) grey image at the pose ``(R_cw, position_w)``; with the pose at the
        end of the exposure, blurred by the motion between them; with ``rng``, sensor noise."""
        R_cw = np.asarray(R_cw, float)
        p = np.asarray(position_w, float)
        if not (np.all(np.isfinite(R_cw)) and np.all(np.isfinite(p))):
            raise ValueError("the camera pose must be finite")
        K = self.K_canvas
        base = self._draw(R_cw, p, K)
        img = self._atmosphere(base, R_cw, p, K)
        if self.map_x is not None:
            img = cv2.remap(img, self.map_x, self.map_y, cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
        if R_cw_end is not None and position_w_end is not None and self.config.exposure_s > 0:
            img = self._motion_blur(img, R_cw, p, np.asarray(R_cw_end, float),
                                    np.asarray(position_w_end, float))
        if rng is not None:
            img = self._sensor_noise(img, rng)
        return cv2.convertScaleAbs(cv2.max(img, 0.0))

    def _draw(self, R_cw: NDArray, p: NDArray, K: NDArray) -> NDArray[np.uint8]:
        w, h = self.canvas_size
        img = np.full((h, w), _GRASS, np.uint8)
        # the sky: above the horizon, the image of the ground plane's line at infinity
        horizon = np.linalg.inv(K).T @ (R_cw @ self._down_w())
        sky = _half_plane(horizon, w, h, above=True)
        if sky is not None:
            cv2.fillPoly(img, [np.round(sky * 16).astype(np.int32)], int(_SKY_HORIZON),
                         cv2.LINE_AA, _SHIFT)
        layers = self._project_layers(R_cw, p, K)
        first = self.scene.pavement_start
        for level, layer in zip(self.scene.levels[:first], layers[:first], strict=True):
            if layer.count:
                cv2.fillPoly(img, layer.fixed(w, h), int(level), cv2.LINE_AA, _SHIFT)
        # the thinnest marking (a 0.9 m edge stripe or centreline) where the runway is farthest
        depth = float(((self.runway.corners_w - p) @ R_cw.T)[:, 2].max())
        thinnest_px = _THINNEST_M * K[0, 0] / max(depth, _NEAR_M)
        self._draw_pavement(img, layers[first:], self.scene.levels[first:], thinnest_px)
        return img

    def _project_layers(self, R_cw: NDArray, p: NDArray, K: NDArray) -> list[_Polygons]:
        """Every layer's polygons in canvas pixels, culled to the view and clipped at the near
        plane."""
        w, h = self.canvas_size
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        polys, layer_of = self.scene.polygons, self.scene.layer_of
        pc = (polys - p) @ R_cw.T  # (n, 4, 3) camera frame
        x, y, z = pc[..., 0], pc[..., 1], pc[..., 2]
        # cull what lies wholly beyond one side of the view frustum (or behind the near plane)
        outside = ((z < _NEAR_M).all(axis=1) | (fx * x + cx * z < 0).all(axis=1)
                   | (fx * x + (cx - w) * z > 0).all(axis=1) | (fy * y + cy * z < 0).all(axis=1)
                   | (fy * y + (cy - h) * z > 0).all(axis=1))
        front = ~outside & (z.min(axis=1) >= _NEAR_M)
        q = pc[front] @ K.T
        uv = q[..., :2] / q[..., 2:3]
        out = [_Polygons(_NO_QUADS, []) for _ in self.scene.levels]
        front_layers = layer_of[front]
        for k in np.unique(front_layers):
            out[k] = _Polygons(uv[front_layers == k], [])
        for i in np.flatnonzero(~outside & ~front):
            clipped = _clip_near(pc[i], _NEAR_M) @ K.T
            out[layer_of[i]].others.append(clipped[:, :2] / clipped[:, 2:3])
        return out

    def _draw_pavement(self, img: NDArray[np.uint8], layers: list[_Polygons],
                       levels: list[float], thinnest_px: float) -> None:
        """The runway's pavement and markings, supersampled in their bounding box.

        OpenCV's anti-aliased fill grows a polygon by about 0.65 px (0.56 to 0.71 with the edge's
        direction), its plain fill by half a pixel with a staircase of ±1/2 px; the runway's
        edges must be exact to a few hundredths of a pixel, so the pavement is filled
        anti-aliased at ``S`` times the resolution (:func:`_supersampling`), each polygon
        shrunk by that growth, and averaged down (``INTER_AREA``): what is left is a few
        hundredths of a pixel."""
        pts = [v for layer in layers for v in (layer.quads.reshape(-1, 2), *layer.others)]
        if not any(len(v) for v in pts):
            return
        h, w = img.shape
        allv = np.concatenate(pts)
        x0, y0 = np.maximum(np.floor(allv.min(axis=0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(allv.max(axis=0)).astype(int) + 3, [w, h])
        if x1 <= x0 or y1 <= y0:
            return
        area = (x1 - x0) * (y1 - y0)
        S = _supersampling(area, thinnest_px)
        roi = img[y0:y1, x0:x1]
        big = cv2.resize(roi, ((x1 - x0) * S, (y1 - y0) * S), interpolation=cv2.INTER_NEAREST)
        bw, bh = big.shape[1], big.shape[0]
        origin = np.array([x0, y0], float)
        for level, layer in zip(levels, layers, strict=True):
            if not layer.count:
                continue
            scaled = layer.map(lambda v: S * (v - origin) + (S - 1) / 2.0).eroded(_AA_GROWTH)
            if scaled.count:
                cv2.fillPoly(big, scaled.fixed(bw, bh), int(level), cv2.LINE_AA, _SHIFT)
        img[y0:y1, x0:x1] = cv2.resize(big, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)

    def _down_w(self) -> NDArray[np.float64]:
        return self.runway.R_wr[:, 2]

    def _atmosphere(self, base: NDArray[np.uint8], R_cw: NDArray, p: NDArray, K: NDArray
                    ) -> NDArray[np.float32]:
        """Detail texture, haze, sky gradient and sun glow on the undistorted canvas."""
        cfg = self.config
        w, h = self.canvas_size
        gx, gy = self._low_res_grid()
        rays_c = np.stack([(gx - K[0, 2]) / K[0, 0], (gy - K[1, 2]) / K[1, 1], np.ones_like(gx)], -1)
        rays_w = rays_c @ R_cw  # C_c^w d_c
        norm = np.linalg.norm(rays_w, axis=-1)
        down = rays_w @ self._down_w() / norm  # sine of the depression below the ground plane
        height = max(float((self.runway.corners_w.mean(axis=0) - p) @ self._down_w()), 0.5)
        ground = down > 1e-4
        rng_m = np.where(ground, height / np.maximum(down, 1e-4), np.inf)
        if cfg.visibility_m > 0:
            trans = np.where(ground, np.exp(-3.912 * rng_m / cfg.visibility_m), 0.0)
        else:
            trans = ground.astype(float)
        elevation = np.arcsin(np.clip(-down, -1.0, 1.0))
        sky = _SKY_HORIZON - (_SKY_HORIZON - _SKY_ZENITH) * np.sqrt(np.clip(elevation, 0, None) / 1.2)
        airlight = np.where(ground, _SKY_HORIZON, sky)
        glow = np.zeros_like(gx)
        if cfg.glare > 0:
            sun = self._sun_w()
            angle = np.arccos(np.clip(rays_w @ sun / norm, -1.0, 1.0))
            glow = cfg.glare * (255.0 * np.exp(-0.5 * (angle / 0.03) ** 2)
                                + 90.0 * np.exp(-angle / 0.25) + 25.0)
        # the detail texture fades out where a pixel covers more than about 2 m of ground
        footprint = rng_m / (K[0, 0] * np.maximum(down, 1e-4))
        detail = np.where(ground, 0.12 * np.clip(1.5 / np.maximum(footprint, 1e-3) - 0.5, 0, 1),
                          0.0) if cfg.textures else np.zeros_like(gx)
        # vignetting scales the scene and its airlight alike (motion blur and the lens map,
        # which come after, move the image by a few pixels: the gain hardly changes over that)
        trans_f = self._upsampled("transmission", trans * self._vignette_low)
        detail_f = self._upsampled("detail", detail)
        add_f = self._upsampled("airlight", (airlight * (1.0 - trans) + glow) * self._vignette_low)
        img = self._buffer("image", (h, w))
        np.copyto(img, base)
        rows = np.flatnonzero(detail.max(axis=1) > 0)
        # only the rows where the texture shows, warped at half resolution: its finest octave
        # is 2 texels (1 m) anyway; the coarse grid's last row may lie wholly below the image
        top = max(int(rows[0] - 1) * _LOW_RES, 0) // 2 * 2 if len(rows) else h
        if cfg.textures and top < h:
            half = (w + 1) // 2, (h - top + 1) // 2
            K_half = np.diag([0.5, 0.5, 1.0]) @ K
            K_half[1, 2] -= top / 2
            tex = cv2.resize(self._warped_texture(R_cw, p, K_half, half), (w, h - top),
                             self._buffer("texture", (h, w))[top:], interpolation=cv2.INTER_LINEAR)
            cv2.multiply(tex, detail_f[top:], dst=tex)
            cv2.add(tex, 1.0, dst=tex)
            cv2.multiply(img[top:], tex, dst=img[top:])
        cv2.multiply(img, trans_f, dst=img)
        cv2.add(img, add_f, dst=img)  # OpenCV's float adds: numpy's in-place add took twice as long
        return img

    def _buffer(self, name: str, shape: tuple[int, int]) -> NDArray[np.float32]:
        """A float image kept from frame to frame: a fresh megapixel array costs more in page
        faults than the arithmetic done in it (which is also why a renderer is not to be shared
        between threads)."""
        buf = self._buffers.get(name)
        if buf is None or buf.shape != shape:
            buf = self._buffers[name] = np.empty(shape, np.float32)
        return buf

    def _upsampled(self, name: str, coarse: NDArray) -> NDArray[np.float32]:
        """A field of the coarse grid resized to the canvas (into the buffer ``name``)."""
        w, h = self.canvas_size
        return cv2.resize(coarse.astype(np.float32), (w, h), self._buffer(name, (h, w)),
                          interpolation=cv2.INTER_LINEAR)

    def _sun_w(self) -> NDArray[np.float64]:
        el, az = np.radians(self.config.sun_elevation_deg), np.radians(self.config.sun_azimuth_deg)
        d_r = np.array([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), -math.sin(el)])
        return self.runway.R_wr @ d_r

    def _warped_texture(self, R_cw: NDArray, p: NDArray, K: NDArray, size: tuple[int, int]
                        ) -> NDArray[np.float32]:
        """The detail texture on the runway plane (frame r), tiled, seen from the camera."""
        R_cr = R_cw @ self.runway.R_wr
        t = R_cw @ (self.runway.origin_w - p)
        H = K @ np.column_stack([R_cr[:, 0], R_cr[:, 1], t])  # (x_r, y_r, 1) -> canvas
        S = np.array([[1 / _TEXEL_M, 0, 0], [0, 1 / _TEXEL_M, 0], [0, 0, 1]])
        M = S @ np.linalg.inv(H)
        return cv2.warpPerspective(self.texture, M, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_WRAP)

    def _motion_blur(self, img: NDArray[np.float32], R_cw: NDArray, p: NDArray, R_cw_end: NDArray,
                     p_end: NDArray) -> NDArray[np.float32]:
        """Blur along the image motion of the runway's centre over the exposure."""
        centre = self.runway.corners_w.mean(axis=0)
        a = self.camera.project(centre, R_cw, p, distort=True)[0]
        b = self.camera.project(centre, R_cw_end, p_end, distort=True)[0]
        d = b - a
        length = float(np.hypot(*d)) if np.all(np.isfinite(d)) else 0.0
        if length < 0.75:
            return img
        n = math.ceil(length) | 1
        kernel = np.zeros((n, n), np.float32)
        c = n // 2
        for s in np.linspace(-0.5, 0.5, 4 * n):
            kernel[round(c + s * d[1]), round(c + s * d[0])] += 1.0
        return cv2.filter2D(img, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REPLICATE)

    def _noise_bank(self) -> NDArray[np.float32]:
        """Normal deviates twice the image's size, drawn once from the renderer's seed (so that
        an image depends only on the seed and the frame's generator)."""
        if self._bank is None:
            h, w = self.camera.height, self.camera.width
            self._bank = np.random.default_rng([self.seed, 92]).standard_normal(
                (2 * h, 2 * w), dtype=np.float32)
        return self._bank

    def _sensor_noise(self, img: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
        cfg = self.config
        if cfg.read_noise_dn == 0 and cfg.shot_noise_gain == 0:
            return img
        # a random window of a noise bank twice the image: drawing a megapixel of normals per
        # frame would cost more than the rest of the rendering
        h, w = img.shape
        i, j = rng.integers(0, h), rng.integers(0, w)
        window = self._noise_bank()[i:i + h, j:j + w]
        sign = -1.0 if rng.random() < 0.5 else 1.0
        # the image is not negative here (its detail texture would need an 8 σ dip), so the
        # variance is formed in one pass
        sigma = cv2.sqrt(cv2.addWeighted(img, cfg.shot_noise_gain, img, 0.0, cfg.read_noise_dn**2))
        # the window is read in place and its sign is the product's scale: no copies
        cv2.add(img, cv2.multiply(window, sigma, scale=sign), dst=img)
        return img


@dataclass(frozen=True)
class _Polygons:
    """A layer's polygons in pixels: the quadrilaterals as one (n, 4, 2) array, the others
    (clipped at the near plane) one by one. Kept apart because drawing handles them apart: the
    quadrilaterals at once, the rest in a loop (fillPoly gets the others first)."""

    quads: NDArray[np.float64]
    others: list[NDArray]

    @property
    def count(self) -> int:
        return len(self.quads) + len(self.others)

    def map(self, fn) -> _Polygons:
        """The polygons with ``fn`` applied to their vertices (an array's rows)."""
        return _Polygons(fn(self.quads), [fn(p) for p in self.others])

    def fixed(self, w: int, h: int) -> list[NDArray[np.int32]]:
        """fillPoly's fixed-point vertices, kept within a few image sizes (a vertex near the
        near plane projects very far)."""
        limit = 8.0 * max(w, h) * 16
        out = [np.clip(np.round(p * 16), -limit, limit).astype(np.int32) for p in self.others]
        if len(self.quads):
            out += list(np.clip(np.round(self.quads * 16), -limit, limit).astype(np.int32))
        return out

    def eroded(self, delta: float) -> _Polygons:
        """Every polygon with each edge moved inward by ``delta`` (:func:`_erode`), the vanished
        ones dropped."""
        others = [e for p in self.others for e in [_erode(p, delta)] if e is not None]
        return _Polygons(_erode_quads(self.quads, delta) if len(self.quads) else self.quads, others)


_NO_QUADS = np.zeros((0, 4, 2))
_NEXT, _PREV = np.array([1, 2, 3, 0]), np.array([3, 0, 1, 2])


def _supersampling(area_px: int, thinnest_px: float) -> int:
    """The pavement's supersampling factor for a bounding box of ``area_px`` pixels whose
    thinnest marking is ``thinnest_px`` wide: 4, 2 or 1 by the box's size (what the step
    edges need to be exact to a few hundredths of a pixel), raised until that marking is
    wider than ``2.5 _AA_GROWTH`` supersampled pixels, within ``_SUPERSAMPLED_PX`` supersampled
    pixels and ``_MAX_SUPERSAMPLING``.

    A polygon thinner than twice the fill's growth cannot be shrunk to compensate it, and an
    edge stripe is one long quadrilateral whose image narrows toward the far end: beyond where
    it is ``2 _AA_GROWTH / S`` px wide its compensated outline turns inside out. At the former
    factor of 4 that was beyond ~3 km from the camera (a 0.9 m stripe, 1108 px focal length),
    and the edges' far part was drawn wrong by a tenth of a pixel, enough to tilt a far
    runway's fitted edges and to correlate their errors from frame to frame. A far runway's
    box is small, so it affords the factor; near the runway the budget holds it at 2, and the
    stripes' farthest tenth is still drawn so."""
    base = 4 if area_px <= 200_000 else 2 if area_px <= 800_000 else 1
    needed = math.ceil(2.5 * _AA_GROWTH / max(thinnest_px, 1e-6))
    affordable = math.sqrt(_SUPERSAMPLED_PX / max(area_px, 1))
    return int(max(base, min(needed, affordable, _MAX_SUPERSAMPLING)))


def _erode_quads(q: NDArray, delta: float) -> NDArray[np.float64]:
    """:func:`_erode` of quadrilaterals (n, 4, 2) at once; the vanished ones dropped."""
    edges = q[:, _NEXT] - q  # np.roll by index: the quadrilaterals' vertices in turn
    length = np.hypot(edges[..., 0], edges[..., 1])
    good = np.all(length > 1e-9, axis=1)
    normal = np.stack([-edges[..., 1], edges[..., 0]], axis=-1) / np.maximum(length, 1e-12)[..., None]
    centre = q.mean(axis=1, keepdims=True)
    flip = np.einsum("nij,nij->ni", normal, centre - q) < 0
    normal = np.where(flip[..., None], -normal, normal)  # inward
    offset = np.einsum("nij,nij->ni", normal, q) + delta
    n_prev, o_prev = normal[:, _PREV], offset[:, _PREV]
    det = n_prev[..., 0] * normal[..., 1] - n_prev[..., 1] * normal[..., 0]
    good &= np.all(np.abs(det) > 1e-9, axis=1)
    det = np.where(np.abs(det) > 1e-9, det, 1.0)
    x = (o_prev * normal[..., 1] - offset * n_prev[..., 1]) / det
    y = (n_prev[..., 0] * offset - normal[..., 0] * o_prev) / det
    shrunk = np.stack([x, y], axis=-1)
    area = lambda v: 0.5 * np.sum(v[..., 0] * v[:, _NEXT, 1]  # noqa: E731
                                  - v[..., 1] * v[:, _NEXT, 0], axis=1)
    a0, a1 = area(q), area(shrunk)
    good &= (a0 * a1 > 0) & (np.abs(a1) <= np.abs(a0))
    return shrunk[good]


def _erode(poly: NDArray, delta: float) -> NDArray | None:
    """A convex polygon with every edge moved inward by ``delta`` (None when it vanishes)."""
    n = len(poly)
    if n < 3:
        return None
    edges = np.roll(poly, -1, axis=0) - poly
    length = np.hypot(edges[:, 0], edges[:, 1])
    if np.any(length < 1e-9):
        keep = np.concatenate([length >= 1e-9])
        poly = poly[keep]
        if len(poly) < 3:
            return None
        return _erode(poly, delta)
    normal = np.column_stack([-edges[:, 1], edges[:, 0]]) / length[:, None]
    centre = poly.mean(axis=0)
    flip = np.einsum("ij,ij->i", normal, centre - poly) < 0
    normal[flip] *= -1.0  # inward
    offset = np.einsum("ij,ij->i", normal, poly) + delta
    # vertex i is where edge i-1 and edge i meet
    n_prev, o_prev = np.roll(normal, 1, axis=0), np.roll(offset, 1)
    det = n_prev[:, 0] * normal[:, 1] - n_prev[:, 1] * normal[:, 0]
    if np.any(np.abs(det) < 1e-9):
        return poly
    x = (o_prev * normal[:, 1] - offset * n_prev[:, 1]) / det
    y = (n_prev[:, 0] * offset - normal[:, 0] * o_prev) / det
    out = np.column_stack([x, y])
    # vanished (or turned inside out) when the shrunk polygon's orientation flips
    if _signed_area(out) * _signed_area(poly) <= 0 or abs(_signed_area(out)) > abs(_signed_area(poly)):
        return None
    return out


def _signed_area(poly: NDArray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(x @ np.roll(y, -1) - y @ np.roll(x, -1))


def _half_plane(line: NDArray, w: int, h: int, above: bool) -> NDArray | None:
    """The part of the rectangle [0, w] x [0, h] (with a margin) where ``line · (u, v, 1)`` is
    negative (``above``: the sky side, where the ground plane's normal points away), a polygon."""
    m = 4.0
    box = np.array([[-m, -m], [w + m, -m], [w + m, h + m], [-m, h + m]])
    sign = 1.0 if above else -1.0
    vals = sign * (box @ line[:2] + line[2])
    out = []
    for i in range(4):
        a, b, va, vb = box[i], box[(i + 1) % 4], vals[i], vals[(i + 1) % 4]
        if va < 0:
            out.append(a)
        if (va < 0) != (vb < 0):
            out.append(a + va / (va - vb) * (b - a))
    return np.array(out) if len(out) >= 3 else None
