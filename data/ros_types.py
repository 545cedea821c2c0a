"""ROS 2 message types: the rosbags type store with the standard messages and our own.

rosbags (``rosbags.typesys``) provides the ROS 2 message classes, their ``ros2msg`` definitions
(what an MCAP schema record holds) and a generated CDR (de)serializer that decodes about three
times faster than mcap-ros2-support's dynamic one (``python -m tools.bench_io decoders``). Its message classes
are dataclasses: building one with a misspelled or a missing field raises, so nothing is ever
written with a silent default.

Our own messages (``runway_nav/msg/*``) are defined here, documented in ``docs/messages.md``.
"""

from __future__ import annotations

from functools import lru_cache

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

RUNWAY_LINE_MSG = """\
# One image line a*u + b*v + c = 0 in undistorted pixel coordinates (u column, v row),
# a^2 + b^2 = 1 and c <= 0 (the normal points from the image origin to the line).
float64 a
float64 b
float64 c
# Row-major 2x2 covariance of (theta, rho) with a = cos(theta), b = sin(theta), c = -rho:
# [rad^2, rad*px, rad*px, px^2]. All zero when unknown.
float64[4] covariance
# Number of edge points the line was fitted to (0 if not fitted).
uint32 num_points
"""

RUNWAY_LINES_MSG = """\
# The runway lines detected in one camera image (paper: Liu et al. 2018, Fig. 2).
# header.stamp is the image's stamp; header.frame_id its camera's optical frame.
std_msgs/Header header
runway_nav/RunwayLine left
runway_nav/RunwayLine right
# The zero line (a = b = c = 0) where the threshold is out of view (the edges only).
runway_nav/RunwayLine threshold
# The far-end line is optional: has_far_end says whether far_end holds one.
bool has_far_end
runway_nav/RunwayLine far_end
# Detector confidence in [0, 1].
float32 quality
"""

FILTER_DIAGNOSTICS_MSG = """\
# One measurement update of the navigation filter.
std_msgs/Header header
# Which measurement (e.g. "vision_position").
string measurement
# Innovation y = z - h(x) and the diagonal of its covariance S.
float64[] innovation
float64[] innovation_variance
# Normalised innovation squared y^T S^-1 y and its degrees of freedom.
float64 nis
uint32 dof
# True when the update was applied, false when the gate rejected it.
bool accepted
string reason
"""

CUSTOM_TYPES = {
    "runway_nav/msg/RunwayLine": RUNWAY_LINE_MSG,
    "runway_nav/msg/RunwayLines": RUNWAY_LINES_MSG,
    "runway_nav/msg/FilterDiagnostics": FILTER_DIAGNOSTICS_MSG,
}


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """ROS 2 Humble standard messages plus ``runway_nav/msg/*``."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in CUSTOM_TYPES.items():
        store.register(get_types_from_msg(text, name))
    return store


def msgdef(typename: str) -> str:
    """The ``ros2msg`` schema text of ``typename`` with its dependencies (MCAP schema data)."""
    text, _ = typestore().generate_msgdef(typename, ros_version=2)
    return text


def msg_class(typename: str) -> type:
    """The message dataclass of ``typename``."""
    return typestore().types[typename]
