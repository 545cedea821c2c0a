"""Damaged, foreign and odd inputs to the log reader: one clear LogError or a warning with
salvage, never another exception, and no read allocating far beyond the file's size."""

import struct
import tracemalloc
import warnings

import numpy as np
import pytest

from data.errors import LogError, LogFormatError, TopicError
from data.events import ImageEvent, TransformEvent
from data.mcap_reader import LogReader, LogWarning, inspect_log
from data.mcap_writer import LogWriter
from data.transforms import TransformTree

MAGIC = b"\x89MCAP0\r\n"


def _imu_log(path, n=400, chunk_size=16 * 1024):
    with LogWriter(path, chunk_size=chunk_size) as log:
        for k in range(n):
            log.imu("/imu", 100.0 + 0.005 * k, "imu_link", [0.0, 0.0, 0.0], [0.0, 0.0, -9.8])
    return path


def _records(data):
    """(offset, opcode, length) of the top-level records after the magic."""
    pos, out = len(MAGIC), []
    while pos + 9 <= len(data) - len(MAGIC):
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((pos, op, length))
        pos += 9 + length
    return out


def _read_all(path):
    """Everything a user's read does: inspect, then iterate with nothing required."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reader = LogReader(path, required=())
        events = list(reader)
    return reader, events, [str(w.message) for w in caught if issubclass(w.category, LogWarning)]


def _peak_bytes(fn):
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_chunk_records_length_of_2_63_is_damage_not_overflow(tmp_path):
    path = _imu_log(tmp_path / "big_len.mcap")
    data = bytearray(path.read_bytes())
    chunk = next(pos for pos, op, _ in _records(data) if op == 0x06)
    compression_len = struct.unpack_from("<I", data, chunk + 9 + 28)[0]
    records_length_at = chunk + 9 + 28 + 4 + compression_len
    struct.pack_into("<Q", data, records_length_at, 2**63 + 5)
    path.write_bytes(bytes(data))
    size = len(data)
    peak = _peak_bytes(lambda: _read_all(path))
    reader, _, messages = _read_all(path)
    assert not reader.report.complete
    assert any("damaged" in m or "truncated" in m for m in messages)
    assert peak < 20 * size + 2_000_000


def test_a_summary_length_near_4_gib_does_not_allocate_it(tmp_path):
    path = _imu_log(tmp_path / "summary_len.mcap")
    data = bytearray(path.read_bytes())
    footer_at = len(data) - len(MAGIC) - 29
    summary_start = struct.unpack_from("<Q", data, footer_at + 9)[0]
    # the first summary record's length field
    struct.pack_into("<Q", data, summary_start + 1, 2**32 - 7)
    path.write_bytes(bytes(data))
    peak = _peak_bytes(lambda: inspect_log(path))
    assert peak < 20 * len(data) + 2_000_000
    _, events, _ = _read_all(path)
    assert len(events) == 400  # the data section is intact: nothing lost


@pytest.mark.parametrize("size", [8, 9, 20, 36])
def test_tiny_files_with_the_magic_name_the_file(tmp_path, size):
    path = tmp_path / f"tiny{size}.mcap"
    path.write_bytes((MAGIC + bytes(64))[:size])
    with pytest.raises(TopicError, match=str(path)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LogWarning)
            LogReader(path)  # IMU required: the error names the file and says there is none
    reader, events, messages = _read_all(path)
    assert events == [] and not reader.report.complete and messages


@pytest.mark.parametrize("content, what", [(b"", "empty"), (b"\x89MC", "shorter than"),
                                           (b"PK\x03\x04" + bytes(40), "without the MCAP magic")])
def test_empty_short_and_foreign_files_are_not_mcap(tmp_path, content, what):
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(LogFormatError, match=f"not an MCAP file \\({what}"):
        LogReader(path, required=())


def test_a_bag_folder_reads_its_mcap(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    _imu_log(bag / "bag_0.mcap", n=10)
    _, events, _ = _read_all(bag)
    assert len(events) == 10
    _imu_log(bag / "bag_1.mcap", n=10)
    with pytest.raises(LogFormatError, match=r"2 \.mcap files"):
        LogReader(bag)
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogFormatError, match=r"no \.mcap file"):
        LogReader(tmp_path / "empty")


def test_an_unsupported_raw_encoding_is_named():
    event = ImageEvent(1.0, "/cam/raw", "cam", "yuv422", bytes(8 * 4 * 2), 8, 4, 16)
    with pytest.raises(LogError, match=r"'yuv422'.*mono8"):
        event.gray()


@pytest.mark.parametrize("rotation, translation, what", [
    ([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], "not a unit quaternion"),
    ([0.0, 0.0, np.nan, 1.0], [0.0, 0.0, 0.0], "not a unit quaternion"),
    ([0.0, 0.0, 0.0, 1.0], [0.0, np.inf, 0.0], "not finite")])
def test_transforms_that_are_not_rigid_motions_are_errors(rotation, translation, what):
    event = TransformEvent(0.0, "/tf_static", "base_link", "camera", np.array(translation),
                           np.array(rotation), True)
    with pytest.raises(LogError, match=f"'base_link' <- 'camera'.*{what}"):
        TransformTree([event])


def test_a_writer_that_fails_at_finish_leaves_the_previous_file(tmp_path, monkeypatch):
    """A full disk at the summary: no half-written log under the name, no handle left open."""
    import os

    from mcap.writer import Writer

    path = _imu_log(tmp_path / "log.mcap", n=5)
    before = path.read_bytes()
    opened = []
    real_open = type(path).open

    def tracking_open(self, *args, **kwargs):
        handle = real_open(self, *args, **kwargs)
        opened.append(handle)
        return handle

    def full_disk(self):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(type(path), "open", tracking_open)
    monkeypatch.setattr(Writer, "finish", full_disk)
    with pytest.raises(OSError, match="No space left"), LogWriter(path) as log:
        log.imu("/imu", 1.0, "imu_link", [0, 0, 0], [0, 0, -9.8])
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["log.mcap"]  # the partial file is gone
    assert opened and all(handle.closed for handle in opened)


def test_a_transform_cycle_is_an_error_and_a_repeat_is_an_update():
    def tf(parent, child, x):
        return TransformEvent(0.0, "/tf_static", parent, child, np.array([x, 0.0, 0.0]),
                              np.array([0.0, 0.0, 0.0, 1.0]), True)

    tree = TransformTree([tf("base_link", "imu_link", 1.0), tf("base_link", "camera", 2.0)])
    tree.add(tf("base_link", "camera", 3.0))  # the same edge again: replaced
    _, t = tree.lookup("imu_link", "camera")
    np.testing.assert_allclose(t, [2.0, 0.0, 0.0])
    with pytest.raises(LogError, match="'imu_link' and 'camera' are already connected"):
        tree.add(tf("imu_link", "camera", 5.0))
