"""Typed errors of the fusion layer."""

from __future__ import annotations


class FusionError(ValueError):
    """Base class of the errors the fusion layer raises on bad input."""


class InvalidImuError(FusionError):
    """IMU samples that cannot be integrated: NaN/Inf, wrong shape, time not increasing."""
