"""Typed errors raised by the vision layer.

Every error says what is wrong with the input in words a navigation engineer can act on; callers
that process logs catch :class:`VisionError` and count the frame as rejected.
"""

from __future__ import annotations


class VisionError(ValueError):
    """Base class of every error the vision layer raises on bad input."""


class InvalidInputError(VisionError):
    """Input that is not a number, has the wrong shape, or is outside its physical domain."""


class DegenerateGeometryError(VisionError):
    """Input that is well formed but does not determine a runway pose.

    ``reason`` is a stable short code (see :class:`vision.pose.Status`) so that batch callers can
    tabulate rejections without parsing messages.
    """

    def __init__(self, message: str, reason: str = "degenerate") -> None:
        super().__init__(message)
        self.reason = reason


class VerticalLineError(VisionError):
    """A vertical image line asked for in the paper's form ``r + k c + q = 0``, which cannot hold it."""
