"""Approach scenario: every parameter of a simulated approach, loadable from TOML.

A scenario is a tree of frozen dataclasses with the defaults of the built-in default scenario
(1280×720 camera with a 60° horizontal field of view, 3,000 × 45 m runway, start 4 km before the
threshold at 70 m/s on a 3° glide path, tactical IMU at 200 Hz, camera 2 m ahead of and 0.5 m
below the IMU, pitched 4° down, 20 Hz). Angles in the file are degrees (``*_deg``), everything
else SI. Loading is strict: an unknown key, a wrong type or an out-of-range value is a
:class:`ConfigError` naming the key.

Example ``scenario.toml``::

    seed = 7
    [approach]
    start_distance_m = 3000.0
    lateral_offset_m = 20.0
    [imu]
    grade = "industrial"
    [camera]
    distortion = [-0.1, 0.02, 0.0, 0.0, 0.0]
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fusion.imu_model import PRESETS
from tools.configfile import ConfigError, build, check, load_toml
from vision.runway import Runway


@dataclass(frozen=True)
class RunwayConfig:
    length_m: float = 3000.0
    width_m: float = 45.0
    #: optional surveyed corners [[x, y, z] x4] in w (threshold-left, threshold-right, far-right,
    #: far-left); overrides length and width
    corners_m: tuple[tuple[float, float, float], ...] | None = None

    def build(self) -> Runway:
        """The runway model: the surveyed corners when given, else the rectangle."""
        if self.corners_m is not None:
            return Runway.from_corners(np.asarray(self.corners_m, float))
        return Runway.from_dimensions(self.length_m, self.width_m)

    def validate(self, key: str) -> None:
        check(self.length_m > 0 and self.width_m > 0, key, "length_m and width_m must be positive")
        check(self.length_m > self.width_m, key, "a runway is longer than it is wide")
        if self.corners_m is not None:
            check(len(self.corners_m) == 4 and all(len(c) == 3 for c in self.corners_m),
                   f"{key}.corners_m", "four [x, y, z] corners")


@dataclass(frozen=True)
class EarthConfig:
    latitude_deg: float | None = None
    height_m: float = 0.0
    runway_heading_deg: float = 0.0
    earth_rotation: bool = False
    spherical: bool = False

    def validate(self, key: str) -> None:
        if self.latitude_deg is not None:
            check(-90 <= self.latitude_deg <= 90, f"{key}.latitude_deg", "must be in [-90, 90]")
        check(not self.earth_rotation or self.latitude_deg is not None, f"{key}.earth_rotation",
               "needs latitude_deg")


@dataclass(frozen=True)
class ApproachConfig:
    start_distance_m: float = 4000.0  # before the threshold
    duration_s: float | None = None  # default: until end_distance_m
    end_distance_m: float = 0.0  # before the threshold (0: the threshold)
    ground_speed_mps: float = 70.0
    glide_slope_deg: float = 3.0
    reference_point_m: float = 300.0  # aim point, distance past the threshold
    lateral_offset_m: float = 0.0  # + right of the centreline
    vertical_offset_m: float = 0.0  # + above the glide path
    flare_length_m: float = 0.0  # softplus flare scale; 0: no flare
    angle_of_attack_deg: float = 2.5  # body pitch above the flight path
    crosswind_mps: float = 0.0  # from the left positive: the nose crabs left

    def validate(self, key: str) -> None:
        check(self.ground_speed_mps > 0, f"{key}.ground_speed_mps", "must be positive")
        check(0 < self.glide_slope_deg < 30, f"{key}.glide_slope_deg", "must be in (0, 30)")
        check(self.start_distance_m > self.end_distance_m, key,
               "start_distance_m must exceed end_distance_m")
        check(self.flare_length_m >= 0, f"{key}.flare_length_m", "must be >= 0")
        check(abs(self.crosswind_mps) < self.ground_speed_mps, f"{key}.crosswind_mps",
               "must be smaller than the ground speed")
        if self.duration_s is not None:
            check(self.duration_s > 0, f"{key}.duration_s", "must be positive")


@dataclass(frozen=True)
class TurbulenceConfig:
    path_sigma_m: float = 1.0  # RMS lateral and vertical path perturbation
    attitude_sigma_deg: float = 0.5  # RMS roll, pitch, yaw perturbation
    min_frequency_hz: float = 0.02
    max_frequency_hz: float = 0.5
    components: int = 6

    def validate(self, key: str) -> None:
        check(self.path_sigma_m >= 0 and self.attitude_sigma_deg >= 0, key, "sigmas must be >= 0")
        check(0 < self.min_frequency_hz < self.max_frequency_hz, key,
               "need 0 < min_frequency_hz < max_frequency_hz")
        check(self.components >= 1, f"{key}.components", "must be at least 1")


@dataclass(frozen=True)
class ImuConfig:
    grade: str = "tactical"
    rate_hz: float = 200.0
    stamp_jitter_s: float = 0.0  # σ of the sample times around the nominal grid
    bias_correlation_time_s: float | None = None  # default: the grade's
    # turn-on bias per axis (x, y, z of the body) in σ of the grade; empty: drawn from the seed.
    # A Monte Carlo sets them from a stratified design (tools.sim.monte_carlo)
    gyro_turn_on_sigmas: tuple[float, ...] = ()
    accel_turn_on_sigmas: tuple[float, ...] = ()

    def validate(self, key: str) -> None:
        for name in ("gyro_turn_on_sigmas", "accel_turn_on_sigmas"):
            values = getattr(self, name)
            check(len(values) in (0, 3) and all(np.isfinite(values)), f"{key}.{name}",
                  "takes three finite numbers (x, y, z) or none")
        check(self.grade in PRESETS, f"{key}.grade", f"unknown grade {self.grade!r}; presets: "
               f"{', '.join(PRESETS)}")
        check(self.rate_hz > 0, f"{key}.rate_hz", "must be positive")
        check(0 <= self.stamp_jitter_s < 0.25 / self.rate_hz, f"{key}.stamp_jitter_s",
               "must be >= 0 and well below the sample interval")


@dataclass(frozen=True)
class CameraConfig:
    width: int = 1280
    height: int = 720
    hfov_deg: float = 60.0
    distortion: tuple[float, ...] = ()
    rate_hz: float = 20.0
    mount_pitch_deg: float = -4.0  # negative: looking down
    mount_yaw_deg: float = 0.0
    mount_roll_deg: float = 0.0
    lever_arm_m: tuple[float, float, float] = (2.0, 0.0, 0.5)  # camera in body FRD
    latency_s: float = 0.0  # exposure to stamp
    pixel_noise_px: float = 0.5

    def validate(self, key: str) -> None:
        check(self.width > 0 and self.height > 0, key, "width and height must be positive")
        check(0 < self.hfov_deg < 180, f"{key}.hfov_deg", "must be in (0, 180)")
        check(len(self.distortion) in (0, 4, 5, 8, 12, 14), f"{key}.distortion",
               "takes 0, 4, 5, 8, 12 or 14 OpenCV coefficients")
        check(self.rate_hz > 0, f"{key}.rate_hz", "must be positive")
        check(len(self.lever_arm_m) == 3, f"{key}.lever_arm_m", "needs three numbers")
        check(self.latency_s >= 0, f"{key}.latency_s", "must be >= 0")
        check(self.pixel_noise_px > 0, f"{key}.pixel_noise_px", "must be positive")


@dataclass(frozen=True)
class RenderConfig:
    """The rendered camera images (:mod:`tools.sim.render`). Distances in metres, angles in
    degrees; grey levels are 8-bit digital numbers (DN)."""

    enabled: bool = True  # False: logs carry no images, frames no rendering
    markings: bool = True  # threshold piano keys, designation, centreline, edge, touchdown
    textures: bool = True  # terrain fields, detail texture, tyre marks
    shoulder_width_m: float = 7.5
    stopway_m: float = 60.0  # paved area before the threshold, without runway markings
    taxiway_offset_m: float = 180.0  # centreline to centreline, + right; 0: no taxiway
    taxiway_width_m: float = 23.0
    parallel_road_offset_m: float = -650.0  # a road parallel to the runway, + right; 0: none
    visibility_m: float = 30000.0  # meteorological visibility (Koschmieder haze); 0: none
    sun_elevation_deg: float = 35.0
    sun_azimuth_deg: float = 150.0  # from the landing direction, + clockwise (to the right)
    glare: float = 0.0  # veiling glare and glow around the sun, 0..1
    exposure_s: float = 0.004  # motion blur over the exposure; 0: none
    vignetting: float = 0.25  # relative fall-off at the image corners
    read_noise_dn: float = 1.5  # sensor read noise, σ in DN
    shot_noise_gain: float = 0.05  # shot noise variance per DN of signal
    jpeg_quality: int = 90  # JPEG images in logs and in the detection benchmarks

    def validate(self, key: str) -> None:
        for name in ("shoulder_width_m", "stopway_m", "visibility_m", "exposure_s",
                     "read_noise_dn", "shot_noise_gain", "taxiway_width_m"):
            check(getattr(self, name) >= 0, f"{key}.{name}", "must be >= 0")
        check(0 <= self.glare <= 1, f"{key}.glare", "must be in [0, 1]")
        check(0 <= self.vignetting < 1, f"{key}.vignetting", "must be in [0, 1)")
        check(-10 <= self.sun_elevation_deg <= 90, f"{key}.sun_elevation_deg",
               "must be in [-10, 90]")
        check(self.exposure_s < 0.1, f"{key}.exposure_s", "must be below 0.1 s")
        check(1 <= self.jpeg_quality <= 100, f"{key}.jpeg_quality", "must be in [1, 100]")
        check(self.visibility_m == 0 or self.visibility_m >= 200, f"{key}.visibility_m",
               "must be 0 (clear) or at least 200 m")
        check(self.taxiway_offset_m == 0 or self.taxiway_width_m > 0, f"{key}.taxiway_width_m",
               "must be positive when there is a taxiway")


#: ``runway-nav simulate --render PRESET``: the conditions the detector is proved in
RENDER_PRESETS: dict[str, dict[str, Any]] = {
    "clear": {},
    "haze": {"visibility_m": 6000.0},
    "low-sun": {"sun_elevation_deg": 4.0, "sun_azimuth_deg": 12.0, "glare": 0.7},
    "plain": {"markings": False, "textures": False, "taxiway_offset_m": 0.0,
              "parallel_road_offset_m": 0.0, "vignetting": 0.0, "exposure_s": 0.0},
    "none": {"enabled": False},
}


@dataclass(frozen=True)
class Scenario:
    """A complete simulated approach. ``seed`` drives every random draw."""

    seed: int = 0
    runway: RunwayConfig = field(default_factory=RunwayConfig)
    earth: EarthConfig = field(default_factory=EarthConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    turbulence: TurbulenceConfig = field(default_factory=TurbulenceConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    render: RenderConfig = field(default_factory=RenderConfig)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if dataclasses.is_dataclass(value):
                value.validate(f.name)

    @property
    def duration_s(self) -> float:
        a = self.approach
        if a.duration_s is not None:
            return a.duration_s
        return (a.start_distance_m - a.end_distance_m) / a.ground_speed_mps

    def replace(self, **sections: dict[str, Any]) -> Scenario:
        """A copy with some fields changed: ``scenario.replace(imu={"grade": "consumer"})``."""
        changes: dict[str, Any] = {}
        for name, values in sections.items():
            current = getattr(self, name)
            changes[name] = (dataclasses.replace(current, **values) if isinstance(values, dict)
                             else values)
        return dataclasses.replace(self, **changes)


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Build and validate a :class:`Scenario` from parsed TOML (or any nested dict)."""
    return build(Scenario, data, "")


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario TOML file (``tomllib``)."""
    path = Path(path)
    data = load_toml(path, "scenario")
    try:
        return scenario_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
