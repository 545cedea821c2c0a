"""Earth model of the runway frame: gravity and Earth rotation expressed in ``w``.

The navigation frame is the paper's runway frame ``w`` (x right, y back toward the approach,
z down), a local-level frame fixed to the Earth at the runway centre. Mechanizing in it (Groves,
*Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems*, 2nd ed., §5.4, the
local-tangent-plane frame) needs only the gravity vector and the Earth rate in ``w``.

* Gravity magnitude: WGS 84 normal gravity (Somigliana) at the runway latitude with the free-air
  height correction (Groves eq. 2.134); 9.80665 m/s² when no latitude is given.
* Gravity direction: along +z_w (flat Earth, the default) or, with ``spherical=True``, toward the
  Earth's centre below the runway, which is right over the kilometres of an approach (the vertical
  tilts by 0.16 mrad per km: ignoring it costs a free INS about 7 m over a 4 km approach).
* Earth rate ``ω_ie`` in ``w``, from the latitude and the runway's true heading (the direction of
  landing, -y_w, clockwise from true north); off unless asked for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fusion.errors import FusionError

STANDARD_GRAVITY = 9.80665
# WGS 84
OMEGA_IE = 7.292115e-5
A_WGS84 = 6378137.0
F_WGS84 = 1.0 / 298.257223563
E2_WGS84 = F_WGS84 * (2.0 - F_WGS84)
GAMMA_E = 9.7803253359
K_SOMIGLIANA = 0.00193185265241
M_WGS84 = OMEGA_IE**2 * A_WGS84**2 * (1 - F_WGS84) * A_WGS84 / 3.986004418e14


def normal_gravity(latitude: float, height: float = 0.0) -> float:
    """WGS 84 normal gravity magnitude, m/s², at geodetic ``latitude`` (rad) and ``height`` (m)."""
    s2 = math.sin(latitude) ** 2
    g0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / math.sqrt(1.0 - E2_WGS84 * s2)
    return g0 * (1.0 - 2.0 / A_WGS84 * (1.0 + F_WGS84 + M_WGS84 - 2.0 * F_WGS84 * s2) * height
                 + 3.0 * height**2 / A_WGS84**2)


def gaussian_radius(latitude: float) -> float:
    """Gaussian mean radius of curvature sqrt(R_N R_E), m."""
    s2 = math.sin(latitude) ** 2
    return A_WGS84 * math.sqrt(1.0 - E2_WGS84) / (1.0 - E2_WGS84 * s2)


@dataclass(frozen=True)
class EarthModel:
    """Gravity and Earth rotation in the runway frame.

    Parameters
    ----------
    latitude_deg
        Geodetic latitude of the runway; ``None`` for standard gravity and no Earth rotation.
    height_m
        Ellipsoidal height of the runway (the origin of ``w``).
    runway_heading_deg
        True heading of the landing direction (-y_w), degrees clockwise from north.
    earth_rotation
        Include ``ω_ie`` (needs a latitude).
    spherical
        Gravity toward the Earth's centre instead of along +z_w.
    """

    latitude_deg: float | None = None
    height_m: float = 0.0
    runway_heading_deg: float = 0.0
    earth_rotation: bool = False
    spherical: bool = False

    def __post_init__(self) -> None:
        if self.latitude_deg is None:
            if self.earth_rotation:
                raise FusionError("Earth rotation needs the runway latitude (latitude_deg)")
        elif not (math.isfinite(self.latitude_deg) and -90.0 <= self.latitude_deg <= 90.0):
            raise FusionError(f"latitude_deg must be in [-90, 90], got {self.latitude_deg}")
        if not math.isfinite(self.height_m) or abs(self.height_m) > 1e4:
            raise FusionError(f"height_m must be a finite height within ±10 km, got {self.height_m}")

    @property
    def gravity_at_origin(self) -> float:
        """Gravity magnitude at the runway (origin of ``w``), m/s²."""
        if self.latitude_deg is None:
            return STANDARD_GRAVITY
        return normal_gravity(math.radians(self.latitude_deg), self.height_m)

    @property
    def radius(self) -> float:
        """Distance from the Earth's centre of curvature to the origin of ``w``, m."""
        lat = 0.0 if self.latitude_deg is None else math.radians(self.latitude_deg)
        return gaussian_radius(lat) + self.height_m

    @property
    def gravity_gradient(self) -> float:
        """d|g|/dz along z_w (down), 1/s²: the free-air gradient; 0 without a latitude."""
        if self.latitude_deg is None:
            return 0.0
        return 2.0 * self.gravity_at_origin / self.radius

    @property
    def omega_ie_w(self) -> NDArray[np.float64]:
        """Earth rotation rate expressed in ``w``, rad/s."""
        if not self.earth_rotation or self.latitude_deg is None:
            return np.zeros(3)
        lat = math.radians(self.latitude_deg)
        psi = math.radians(self.runway_heading_deg)
        # w axes in NED: x_w = (-sin ψ, cos ψ, 0), y_w = (-cos ψ, -sin ψ, 0), z_w = down
        w_n = OMEGA_IE * np.array([math.cos(lat), 0.0, -math.sin(lat)])
        C_nw = np.array([[-math.sin(psi), math.cos(psi), 0.0],
                         [-math.cos(psi), -math.sin(psi), 0.0],
                         [0.0, 0.0, 1.0]])
        return C_nw @ w_n

    def parameters(self) -> NDArray[np.float64]:
        """Packed (g0, dg/dz, spherical flag, radius) for the compiled integrator."""
        return np.array([self.gravity_at_origin, self.gravity_gradient,
                         1.0 if self.spherical else 0.0, self.radius])

    def gravity(self, position_w: ArrayLike) -> NDArray[np.float64]:
        """Gravity vector(s) in ``w`` at runway-frame position(s), m/s² (same model as the INS)."""
        p = np.asarray(position_w, float)
        g0, grad = self.gravity_at_origin, self.gravity_gradient
        if not self.spherical:
            g = np.zeros(p.shape)
            g[..., 2] = g0 + grad * p[..., 2]
            return g
        r_vec = np.array([0.0, 0.0, self.radius]) - p
        r = np.linalg.norm(r_vec, axis=-1, keepdims=True)
        return g0 * (self.radius / r) ** 2 * r_vec / r
