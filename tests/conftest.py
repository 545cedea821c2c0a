import numpy as np
import pytest

from vision.camera import Camera
from vision.runway import Runway


@pytest.fixture
def camera() -> Camera:
    """The default scenario's camera: 1280x720, 60° horizontal field of view."""
    return Camera.from_fov(1280, 720, 60.0)


@pytest.fixture
def runway() -> Runway:
    return Runway.from_dimensions(3000.0, 45.0)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)
