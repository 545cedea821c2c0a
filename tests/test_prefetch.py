"""Frames decoded ahead on a thread (data.prefetch): the same pixels, only the frames asked for."""

import threading
import time

import cv2
import numpy as np
import pytest

from data.errors import LogError
from data.events import ImageEvent
from data.prefetch import DecodeAhead


def _jpeg_frames(n: int) -> list[ImageEvent]:
    rng = np.random.default_rng(7)
    frames = []
    for k in range(n):
        image = rng.integers(0, 255, (48, 64), dtype=np.uint8)
        ok, data = cv2.imencode(".jpg", image)
        assert ok
        frames.append(ImageEvent(0.05 * k, "/camera", "cam", "jpeg", data.tobytes()))
    return frames


class _Counted:
    """An image event that records which frames were decoded."""

    def __init__(self, k: int, decoded: list[int], lock: threading.Lock) -> None:
        self.k, self.decoded, self.lock = k, decoded, lock

    def gray(self):
        with self.lock:
            self.decoded.append(self.k)
        return np.full((2, 2), self.k, np.uint8)


def _counted(n: int) -> tuple[list[_Counted], list[int]]:
    """``n`` counted image events and the list of the frames decoded, in decoding order."""
    decoded: list[int] = []
    lock = threading.Lock()
    return [_Counted(k, decoded, lock) for k in range(n)], decoded


@pytest.mark.parametrize("depth", [0, 3])
def test_frames_decoded_ahead_are_the_frames_opencv_decodes(depth):
    frames = _jpeg_frames(6)
    with DecodeAhead(frames, depth=depth) as ahead:
        for k, event in enumerate(frames):
            image = ahead.take(k)
            expected = cv2.imdecode(np.frombuffer(event.data, np.uint8), cv2.IMREAD_GRAYSCALE)
            np.testing.assert_array_equal(image.gray(), expected)
            assert image.stamp == event.stamp


def test_frames_the_caller_skips_are_not_decoded():
    events, decoded = _counted(12)
    with DecodeAhead(events, depth=2) as ahead:
        assert ahead.take(0).gray()[0, 0] == 0
        ahead.take(1, skip=6)  # frames 1-6 are passed over: 7 and 8 are decoded ahead
        deadline = time.monotonic() + 5.0
        while 8 not in decoded and time.monotonic() < deadline:
            time.sleep(0.001)
        # frames 1 and 2 may have been decoding when the skip came; none after them
        assert 8 in decoded and not set(decoded) & {3, 4, 5, 6}, decoded
        assert ahead.take(7).gray()[0, 0] == 7
    assert set(decoded) - {1, 2} <= {0, 7, 8, 9}


def test_only_every_nth_frame_is_decoded_ahead():
    events, decoded = _counted(20)
    with DecodeAhead(events, depth=2, every=3) as ahead:
        for k in (0, 3, 6):
            assert ahead.take(k).gray()[0, 0] == k
        ahead.take(9, skip=6)  # 9, 12 passed over (skip counts frames): 15 is next
        assert ahead.take(15).gray()[0, 0] == 15
    assert all(k % 3 == 0 for k in decoded) and 15 in decoded, decoded


def test_a_caller_whose_cadence_changes_gets_the_frames_of_its_new_cadence_decoded():
    events, decoded = _counted(40)
    with DecodeAhead(events, depth=2, every=2) as ahead:
        for k in (0, 2, 4):
            assert ahead.take(k).gray()[0, 0] == k
        for k in (8, 12, 16):  # now every 4th (a first pass tracking): 6, 10, 14 not needed
            assert ahead.take(k, every=4).gray()[0, 0] == k
        deadline = time.monotonic() + 5.0
        while 24 not in decoded and time.monotonic() < deadline:
            time.sleep(0.001)
    # 6 was queued at the old cadence (after 4) and may have started before it was passed over
    assert 24 in decoded and not set(decoded) & {10, 14, 18, 22}, decoded
    with pytest.raises(ValueError, match="every"):
        DecodeAhead(events, depth=2).take(0, every=0)


def test_a_missing_frame_is_none_and_a_damaged_one_fails_when_it_is_looked_at():
    frames = _jpeg_frames(3)
    damaged = ImageEvent(0.1, "/camera", "cam", "jpeg", b"\xff\xd8 not a jpeg")
    with DecodeAhead([frames[0], None, damaged], depth=2) as ahead:
        assert ahead.take(0) is not None
        assert ahead.take(1) is None
        image = ahead.take(2)
        with pytest.raises(LogError, match="does not decode"):
            image.gray()


def test_depth_and_stride_are_checked():
    with pytest.raises(ValueError, match="depth"):
        DecodeAhead([], depth=-1)
    with pytest.raises(ValueError, match="every"):
        DecodeAhead([], every=0)
