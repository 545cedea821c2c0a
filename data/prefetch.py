"""Images decoded ahead of their use, on a thread, while the caller works on earlier frames.

A 720p JPEG of the simulated log takes 2.2 ms to decode, mostly entropy decoding (decoded at
half size, 2.0 ms). OpenCV's ``imdecode`` releases the GIL, so a decoding thread runs on the
second core while the detector's Python runs on the first, with no copy between processes.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor

from numpy.typing import NDArray

from data.events import ImageEvent


class DecodedImage:
    """One frame's image whose :meth:`gray` waits for a decode started earlier (or decodes it
    now): it stands in for the :class:`data.events.ImageEvent` it wraps."""

    __slots__ = ("_future", "event")

    def __init__(self, event: ImageEvent, future: Future | None) -> None:
        self.event, self._future = event, future

    @property
    def stamp(self) -> float:
        return self.event.stamp

    def gray(self) -> NDArray:
        """The decoded single-channel image; a decoding error is raised here, as by
        :meth:`data.events.ImageEvent.gray`."""
        if self._future is None:
            return self.event.gray()
        return self._future.result()


class DecodeAhead:
    """The frames of ``images`` (None where a frame is missing) decoded up to ``depth`` frames
    ahead of the one asked for, on one thread (0: none, each frame decoded when it is looked
    at); only frames whose index is a multiple of ``every`` are decoded ahead. Use as a context
    manager, or :meth:`close`.

    ``take(k, skip, every)`` returns frame ``k`` (a :class:`DecodedImage`, or None) and queues
    the decodes of the ``depth`` frames after it, leaving out the first ``skip`` frames from
    ``k`` on (``k`` included), which the caller says it will not look at (an acquisition backing
    off), and taking only multiples of ``every`` (the constructor's unless given: a caller
    whose cadence changes says so); queued decodes of frames passed over, or off the cadence,
    are cancelled where they have not started.
    """

    def __init__(self, images: Sequence[ImageEvent | None], depth: int = 4, every: int = 1
                 ) -> None:
        if depth < 0:
            raise ValueError(f"depth must be >= 0 (0: each frame decoded when looked at), got "
                             f"{depth}")
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.images, self.depth, self.every = images, depth, every
        self._pool = (ThreadPoolExecutor(max_workers=1, thread_name_prefix="decode-ahead")
                      if depth > 0 else None)
        self._futures: dict[int, Future] = {}

    def take(self, k: int, skip: int = 0, every: int | None = None) -> DecodedImage | None:
        every = self.every if every is None else every
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        future = self._futures.pop(k, None)
        if skip > 0 and future is not None:
            future.cancel()
            future = None
        for j in [j for j in self._futures if j < k + skip or j % every]:
            self._futures.pop(j).cancel()
        if self._pool is None:
            return None if self.images[k] is None else DecodedImage(self.images[k], None)
        first = -(-(k + max(skip, 1)) // every) * every
        for j in range(first, min(first + self.depth * every, len(self.images)), every):
            if j not in self._futures and self.images[j] is not None:
                self._futures[j] = self._pool.submit(self.images[j].gray)
        event = self.images[k]
        return None if event is None else DecodedImage(event, future)

    def close(self) -> None:
        for future in self._futures.values():
            future.cancel()
        self._futures.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True)

    def __enter__(self) -> DecodeAhead:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
