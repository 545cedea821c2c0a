"""Typed errors of the log I/O layer; every message names the file, topic or field at fault."""

from __future__ import annotations


class LogError(ValueError):
    """Base class of log I/O errors."""


class TopicError(LogError):
    """A topic that is missing, ambiguous, or of the wrong type."""


class LogFormatError(LogError):
    """A file that is not an MCAP log, or damaged beyond salvage."""
