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
from tools.fuzz_logs import top_level_records

MAGIC = b"\x89MCAP0\r\n"


def _imu_log(path, n=400, chunk_size=16 * 1024, first=0):
    with LogWriter(path, chunk_size=chunk_size) as log:
        for k in range(first, first + n):
            log.imu("/imu", 100.0 + 0.005 * k, "imu_link", [k, 0.0, 0.0], [0.0, 0.0, -9.8])
    return path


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
    chunk = next(pos for pos, op, _ in top_level_records(data) if op == 0x06)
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


def test_a_split_bag_folder_reads_its_files_in_order(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    for i in range(11):  # bag_10 comes after bag_9, not after bag_1
        _imu_log(bag / f"bag_{i}.mcap", n=5, first=5 * i)
    reader, events, messages = _read_all(bag)
    assert [e.gyro[0] for e in events] == list(range(55)) and not messages
    assert reader.report.complete and reader.report.file_size == sum(
        f.stat().st_size for f in bag.glob("*.mcap"))
    assert inspect_log(bag).topics[0].count == 55
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogFormatError, match=r"no \.mcap file"):
        LogReader(tmp_path / "empty")
    with pytest.raises(LogFormatError, match="no such file"):
        LogReader(tmp_path / "missing")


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


# --- damage that no CRC or length check sees; salvage past a damaged chunk --------------------

def _inner_records(data, chunk):
    """(offset, opcode, length) of the records inside an uncompressed chunk at ``chunk``."""
    compression_len = struct.unpack_from("<I", data, chunk + 9 + 28)[0]
    start = chunk + 9 + 28 + 4 + compression_len + 8
    end = start + struct.unpack_from("<Q", data, start - 8)[0]
    pos, out = start, []
    while pos < end:
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((pos, op, length))
        pos += 9 + length
    return out


def test_messages_lost_without_a_crc_to_say_so_are_reported(tmp_path):
    """rosbag2's writer leaves chunk CRCs 0: a damaged message length inside a chunk is found
    only by comparing what was read with the summary's counts."""
    with LogWriter(tmp_path / "log.mcap", chunk_size=16 * 1024, compression="none") as log:
        for k in range(400):
            log.imu("/imu", 100.0 + 0.005 * k, "imu_link", [k, 0.0, 0.0], [0.0, 0.0, -9.8])
    data = bytearray((tmp_path / "log.mcap").read_bytes())
    chunks = [pos for pos, op, _ in top_level_records(data) if op == 0x06]
    struct.pack_into("<I", data, chunks[1] + 9 + 24, 0)  # no CRC, as rosbag2 writes them
    message = next(pos for pos, op, _ in _inner_records(data, chunks[1]) if op == 0x05)
    length = struct.unpack_from("<Q", data, message + 1)[0]
    struct.pack_into("<Q", data, message + 1, length - 40)  # a shorter message, then garbage
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    reader, events, messages = _read_all(path)
    read = {int(e.gyro[0]) for e in events}
    assert reader.report.lost["/imu"] == 400 - reader.report.streams["/imu"].received > 0
    assert not reader.report.complete and len(read) < 400
    assert any("not found in the file; lost to damage" in m for m in messages)
    assert not any("decompress" in m for m in messages)  # the chunk is not compressed


def test_the_read_resumes_at_the_next_chunk_after_a_damaged_chunk_header(tmp_path):
    path = _imu_log(tmp_path / "log.mcap", n=400, chunk_size=8 * 1024)
    data = bytearray(path.read_bytes())
    chunks = [pos for pos, op, _ in top_level_records(data) if op == 0x06]
    assert len(chunks) >= 5
    struct.pack_into("<Q", data, chunks[2] + 1, 2**50)  # the chunk's record length
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    reader, events, messages = _read_all(bad)
    read = [int(e.gyro[0]) for e in events]
    # every chunk but the damaged one is read, in order
    assert read == sorted(read) and read[-1] == 399
    lost = reader.report.lost["/imu"]
    assert 0 < lost < 400 / (len(chunks) - 2) and len(read) == 400 - lost
    assert any(f"damaged record at byte {chunks[2]} of" in m and
               f"resumes at the next chunk (byte {chunks[3]})" in m for m in messages)


def test_a_damaged_chunk_is_named_by_where_it_starts(tmp_path):
    path = _imu_log(tmp_path / "log.mcap", n=400, chunk_size=8 * 1024)
    data = bytearray(path.read_bytes())
    chunks = [pos for pos, op, _ in top_level_records(data) if op == 0x06]
    data[chunks[1] + 200] ^= 0xFF  # inside its compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    _, _, messages = _read_all(bad)
    assert any(f"the chunk at byte {chunks[1]} " in m for m in messages)


def test_a_complete_file_without_a_summary_section_is_not_called_truncated(tmp_path):
    from mcap.writer import IndexType, Writer
    path = tmp_path / "nosummary.mcap"
    from mcap.reader import make_reader

    with LogWriter(tmp_path / "ref.mcap") as log:  # for a valid Imu schema and message
        log.imu("/imu", 1.0, "imu_link", [0.0, 0.0, 0.0], [0.0, 0.0, -9.8])
    with (tmp_path / "ref.mcap").open("rb") as fh:
        schema, channel, message = next(make_reader(fh).iter_messages())
    with path.open("wb") as fh:
        w = Writer(fh, use_statistics=False, use_summary_offsets=False, repeat_channels=False,
                   repeat_schemas=False, index_types=IndexType.NONE)
        w.start("ros2", "test")
        sid = w.register_schema(schema.name, schema.encoding, schema.data)
        cid = w.register_channel("/imu", channel.message_encoding, sid)
        for k in range(5):
            w.add_message(cid, k + 1, message.data, k + 1)
        w.finish()
    reader, events, messages = _read_all(path)
    assert len(events) == 1 and reader.report.complete  # five copies of one stamp
    assert any("no summary section (its writer left it out)" in m for m in messages)
    assert not any("truncated" in m or "lost" in m for m in messages)


def test_a_fuzz_corpus_raises_only_project_errors_within_bounded_memory():
    """A seeded corpus of every mutation of ``tools.fuzz_logs`` (the long run is its command)."""
    from tools.fuzz_logs import fuzz

    table, ok = fuzz(mutants=64, seed=1)
    assert ok, table


def test_a_damaged_first_chunk_does_not_take_the_channel_definitions_with_it(tmp_path):
    path = _imu_log(tmp_path / "log.mcap", n=400, chunk_size=8 * 1024)
    data = bytearray(path.read_bytes())
    chunks = [pos for pos, op, _ in top_level_records(data) if op == 0x06]
    data[chunks[0] + 120] ^= 0xFF  # the chunk that holds the schema and channel records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    reader, events, _ = _read_all(bad)
    assert 400 - 400 / (len(chunks) - 2) < len(events) < 400
    assert reader.report.lost["/imu"] == 400 - len(events)
