"""MCAP log I/O: round trips, other tools' logs, topic selection, damaged files."""

import subprocess
import sys
import warnings

import numpy as np
import pytest
from mcap.writer import Writer

from data.errors import LogError, LogFormatError, TopicError
from data.events import CameraInfoEvent, ImageEvent, ImuEvent, PoseEvent, RunwayLinesEvent
from data.mcap_reader import LogReader, LogWarning, inspect_log
from data.mcap_writer import LogWriter
from data.ros_types import msg_class, msgdef
from tools.sim.log import DEFAULT_EPOCH, write_simulation
from tools.sim.scenario import Scenario
from tools.sim.simulator import simulate
from vision.lines import RunwayLines


@pytest.fixture(scope="module")
def short_sim():
    return simulate(Scenario(seed=4).replace(approach={"duration_s": 3.0}))


@pytest.fixture(scope="module")
def sim_log(short_sim, tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "sim.mcap"
    write_simulation(short_sim, path, images="raw")
    return path


def _events(path, **kwargs):
    reader = LogReader(path, **kwargs)
    return reader, list(reader)


def test_round_trip_every_field(short_sim, sim_log):
    reader, events = _events(sim_log, required=("imu", "image", "camera_info", "runway_lines"))
    assert reader.report.complete and not reader.report.warnings
    imu = [e for e in events if isinstance(e, ImuEvent)]
    assert len(imu) == len(short_sim.imu)
    np.testing.assert_allclose([e.stamp for e in imu], short_sim.imu.t + DEFAULT_EPOCH, atol=1e-6)
    np.testing.assert_array_equal(np.array([e.gyro for e in imu]), short_sim.imu.gyro)
    np.testing.assert_array_equal(np.array([e.accel for e in imu]), short_sim.imu.accel)
    assert {e.frame_id for e in imu} == {"imu_link"}
    info = [e for e in events if isinstance(e, CameraInfoEvent)]
    np.testing.assert_array_equal(info[0].K, short_sim.camera.K)
    assert (info[0].width, info[0].height) == (1280, 720)
    images = [e for e in events if isinstance(e, ImageEvent)]
    assert len(images) == len(short_sim.frames)
    # the renderer is reproducible: the logged image is the one rendered again from the frame
    np.testing.assert_array_equal(images[0].gray(), short_sim.image(short_sim.frames[0]))
    lines = [e for e in events if isinstance(e, RunwayLinesEvent) and e.topic == "/runway/lines"]
    obs = short_sim.frames[0].observation.lines
    got = RunwayLines.from_event(lines[0])
    np.testing.assert_array_equal(got.left.coeffs, obs.left.coeffs)
    np.testing.assert_array_equal(got.threshold.cov, obs.threshold.cov)
    assert (got.far_end is None) == (obs.far_end is None)
    # time order across all streams
    stamps = [e.stamp for e in events if not getattr(e, "static", False)]
    assert np.all(np.diff(stamps) >= 0)


def test_ground_truth_and_static_transforms(short_sim, sim_log):
    _, events = _events(sim_log, topics={"pose": "/ground_truth/odometry"})
    truth = [e for e in events if isinstance(e, PoseEvent)]
    i = round((truth[3].stamp - DEFAULT_EPOCH) * 200)
    np.testing.assert_allclose(truth[3].position, short_sim.truth.position_w[i], atol=1e-12)
    np.testing.assert_allclose(np.abs(truth[3].orientation @ short_sim.truth.quaternion[i]), 1.0)
    tf = {(e.parent, e.child): e for e in events if getattr(e, "static", False)}
    cam = tf[("base_link", "camera_optical")]
    # 2 m ahead, 0.5 m below in FRD is (2, 0, -0.5) in base_link FLU
    np.testing.assert_allclose(cam.translation, [2.0, 0.0, -0.5], atol=1e-12)


def test_jpeg_images_decode_to_gray(short_sim, tmp_path):
    path = tmp_path / "jpeg.mcap"
    write_simulation(short_sim, path, images="jpeg")
    _, events = _events(path, required=("imu", "image"))
    img = next(e for e in events if isinstance(e, ImageEvent))
    assert img.encoding == "jpeg" and img.gray().shape == (720, 1280)


def test_log_written_by_rosbags(tmp_path):
    """rosbags' own rosbag2 writer (its MCAP storage, not the mcap library) and its type store."""
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as BagWriter
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    Imu, Header, Time = (store.types[n] for n in ("sensor_msgs/msg/Imu", "std_msgs/msg/Header",
                                                   "builtin_interfaces/msg/Time"))
    Vec, Quat = store.types["geometry_msgs/msg/Vector3"], store.types["geometry_msgs/msg/Quaternion"]
    bag = tmp_path / "bag"
    rng = np.random.default_rng(1)
    gyro = rng.normal(size=(50, 3))
    with BagWriter(bag, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/sensors/imu", "sensor_msgs/msg/Imu", typestore=store)
        for i in range(50):
            stamp = Time(sec=1700000000 + i // 100, nanosec=(i % 100) * 10_000_000)
            msg = Imu(header=Header(stamp=stamp, frame_id="imu"),
                      orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                      orientation_covariance=np.zeros(9),
                      angular_velocity=Vec(x=gyro[i, 0], y=gyro[i, 1], z=gyro[i, 2]),
                      angular_velocity_covariance=np.zeros(9),
                      linear_acceleration=Vec(x=0.0, y=0.0, z=9.8),
                      linear_acceleration_covariance=np.zeros(9))
            # log time deliberately unlike the stamp: sensor time must come from the header
            writer.write(conn, 5_000_000_000 + i, store.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
    files = list(bag.glob("*.mcap"))
    _, events = _events(files[0])
    assert len(events) == 50
    np.testing.assert_array_equal(np.array([e.gyro for e in events]), gyro)
    assert events[1].stamp == pytest.approx(1700000000.01, abs=1e-6)


def test_foxglove_protobuf_log(tmp_path):
    import cv2
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer as PbWriter

    path = tmp_path / "fox.mcap"
    img = (np.arange(64 * 48) % 251).astype(np.uint8).reshape(48, 64)
    png = cv2.imencode(".png", img)[1].tobytes()
    with path.open("wb") as fh:
        w = PbWriter(fh)

        def put(topic, msg, i):
            w.write_message(topic, msg, log_time=i, publish_time=i)

        for i in range(5):
            ts = Timestamp(seconds=1700000000, nanos=i * 50_000_000)
            put("/cam/compressed", CompressedImage(timestamp=ts, frame_id="cam", data=png,
                                                   format="png"), i)
            put("/cam/raw", RawImage(timestamp=ts, frame_id="cam", width=64, height=48,
                                     encoding="mono8", step=64, data=img.tobytes()), i)
            put("/cam/calibration", CameraCalibration(
                timestamp=ts, frame_id="cam", width=64, height=48, distortion_model="plumb_bob",
                D=[0.1, 0, 0, 0, 0], K=[50, 0, 32, 0, 50, 24, 0, 0, 1]), i)
            put("/truth", PoseInFrame(timestamp=ts, frame_id="runway", pose=Pose(
                position=Vector3(x=1, y=2, z=3), orientation=Quaternion(x=0, y=0, z=0, w=1))), i)
        put("/tf_static", FrameTransform(timestamp=Timestamp(seconds=1700000000),
                                         parent_frame_id="base_link", child_frame_id="cam",
                                         translation=Vector3(x=2), rotation=Quaternion(w=1)), 0)
        w.finish()
    _, events = _events(path, topics={"image": "/cam/raw"}, required=("image", "camera_info"))
    raw = [e for e in events if isinstance(e, ImageEvent)]
    np.testing.assert_array_equal(raw[2].gray(), img)
    assert raw[2].stamp == pytest.approx(1700000000.1)
    info = next(e for e in events if isinstance(e, CameraInfoEvent))
    assert info.K[0, 0] == 50 and info.D[0] == pytest.approx(0.1)
    assert next(e for e in events if isinstance(e, PoseEvent)).position[2] == 3
    _, events = _events(path, topics={"image": "/cam/compressed"}, required=("image",))
    np.testing.assert_array_equal(next(e for e in events if isinstance(e, ImageEvent)).gray(), img)


def _imu_log(path, stamps, gyro=None, topics=("/imu",)):
    with LogWriter(path) as log:
        for topic in topics:
            for i, t in enumerate(stamps):
                g = gyro[i] if gyro is not None else [0.0, 0.0, 0.0]
                log.imu(topic, t, "imu_link", g, [0.0, 0.0, -9.8])


def test_missing_and_ambiguous_topics_list_the_file(tmp_path):
    path = tmp_path / "two.mcap"
    _imu_log(path, np.arange(10) * 0.01 + 1, topics=("/imu_a", "/imu_b"))
    with pytest.raises(TopicError, match=r"(?s)several imu topics.*/imu_a.*sensor_msgs/msg/Imu.*10 messages"):
        LogReader(path)
    with pytest.raises(TopicError, match=r"(?s)no image topic.*/imu_b"):
        LogReader(path, topics={"imu": "/imu_a"}, required=("imu", "image"))
    with pytest.raises(TopicError, match="no topic '/imu_c'"):
        LogReader(path, topics={"imu": "/imu_c"})
    with pytest.raises(TopicError, match="is sensor_msgs/msg/Imu, not a image"):
        LogReader(path, topics={"imu": "/imu_a", "image": "/imu_b"})
    _, events = _events(path, topics={"imu": "/imu_b"})
    assert len(events) == 10 and {e.topic for e in events} == {"/imu_b"}


def test_nan_and_backward_time_are_dropped_and_reported(tmp_path):
    path = tmp_path / "bad_imu.mcap"
    t = np.arange(400) * 0.005 + 10.0
    t[200:] -= 0.3  # a backwards jump of 0.3 s (beyond the reorder window of 0.1 s below)
    gyro = np.zeros((400, 3))
    gyro[[50, 51, 300], 1] = np.nan
    gyro[120, 0] = np.inf
    _imu_log(path, t, gyro)
    reader = LogReader(path, reorder_window=0.1)
    with pytest.warns(LogWarning) as record:
        events = list(reader)
    stats = reader.report.streams["/imu"]
    assert stats.dropped_nonfinite == 4
    # the 60 samples stamped 10.700-10.995 s a second time go backwards in file order: dropped
    # (the last of them repeats 10.995 s exactly: a duplicate)
    assert stats.dropped_backwards + stats.dropped_duplicate == 60 and stats.dropped_late == 0
    assert stats.dropped_backwards >= 59
    assert stats.count == 400 - 4 - 60
    assert np.all(np.diff([e.stamp for e in events]) > 0)
    assert all(np.all(np.isfinite(e.gyro)) for e in events)
    text = " ".join(str(w.message) for w in record)
    assert "non-finite" in text and ("backwards" in text or "reorder window" in text)


def test_duplicates_gaps_and_jitter(tmp_path):
    path = tmp_path / "timing.mcap"
    rng = np.random.default_rng(2)
    t = 5.0 + np.arange(1000) * 0.005 + rng.normal(0, 2e-4, 1000)
    t[500:] += 0.5  # a 0.5 s gap
    t[700] = t[699]  # a duplicate
    _imu_log(path, np.sort(t))
    reader = LogReader(path)
    with pytest.warns(LogWarning, match="duplicate"):
        delivered = np.array([e.stamp for e in reader])
    stats = reader.report.streams["/imu"]
    assert stats.dropped_duplicate == 1
    assert stats.gaps == 1 and stats.max_gap == pytest.approx(0.505, abs=0.002)
    assert stats.rate_hz == pytest.approx(200, rel=0.02)
    # the jitter of the intervals without the gap (it was 15.8 ms with it)
    intervals = np.diff(delivered)
    assert stats.jitter == pytest.approx(np.std(intervals[intervals < 0.1], ddof=1), rel=1e-6)
    assert stats.jitter < 4e-4


def _timing_read(tmp_path, stamps, log_times=None, reorder_window=1.0):
    path = tmp_path / "timing.mcap"
    with LogWriter(path) as log:
        for i, t in enumerate(stamps):
            log.imu("/imu", t, "imu_link", [i, 0.0, 0.0], [0.0, 0.0, -9.8],
                    log_time=None if log_times is None else log_times[i])
    reader = LogReader(path, reorder_window=reorder_window)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        events = list(reader)
    return reader.report.streams["/imu"], events, [str(w.message) for w in caught]


def test_an_unset_stamp_takes_the_log_time_with_a_warning(tmp_path):
    t = 50.0 + np.arange(100) * 0.01
    stamps = t.copy()
    stamps[40] = 0.0  # header.stamp never set by the driver
    stats, events, messages = _timing_read(tmp_path, stamps, log_times=t + 0.002)
    assert stats.unset_stamps == 1 and len(events) == 100
    assert events[0].stamp == 50.0 and events[40].stamp == pytest.approx(t[40] + 0.002)
    assert any("/imu: header stamp unset (0) at log time 50.402000 s" in m for m in messages)


def test_an_early_backward_stamp_is_reported_not_re_sorted(tmp_path):
    stamps = 50.0 + np.arange(200) * 0.01
    stamps[10] -= 0.055  # inside the reorder window, within the first 50 intervals
    stats, events, messages = _timing_read(tmp_path, stamps)
    assert stats.dropped_backwards == 1 and [e.gyro[0] for e in events] == [
        i for i in range(200) if i != 10]
    assert any("stamp went backwards from 50.090000 to 50.045000 s" in m for m in messages)


def test_gaps_in_the_first_intervals_are_counted(tmp_path):
    stamps = 50.0 + np.arange(30) * 0.01
    stamps[5:] += 0.2  # a short stream: its nominal interval comes at the end
    stats, _, messages = _timing_read(tmp_path, stamps)
    assert stats.gaps == 1 and stats.max_gap == pytest.approx(0.21)
    assert stats.jitter < 1e-6  # the gap is not jitter
    assert any("/imu: gap of 0.210 s before t = 50.250000 s" in m for m in messages)


@pytest.mark.parametrize("where", [150, 299])
def test_a_lone_far_future_stamp_is_dropped_with_a_warning(tmp_path, where):
    stamps = 50.0 + np.arange(300) * 0.005
    stamps[where] = 2.0e9  # a corrupted stamp in 2033
    stats, events, messages = _timing_read(tmp_path, stamps)
    assert stats.dropped_stray == 1 and stats.dropped_late == stats.dropped_backwards == 0
    assert [e.gyro[0] for e in events] == [i for i in range(300) if i != where]
    assert stats.gaps == 0  # its neighbours are 2 intervals apart, not a gap
    assert any("2000000000.000000 s" in m and "stray stamp" in m for m in messages)


def test_a_pause_of_the_whole_log_is_a_gap_not_a_stray_stamp(tmp_path):
    stamps = 50.0 + np.arange(300) * 0.005
    stamps[150:] += 5.0  # logging paused for 5 s
    stats, events, _ = _timing_read(tmp_path, stamps)
    assert len(events) == 300 and stats.dropped_stray == 0
    assert stats.gaps == 1 and stats.max_gap == pytest.approx(5.005)


def _chunked_log(path, n=2000):
    with LogWriter(path, chunk_size=16 * 1024) as log:
        for i in range(n):
            log.imu("/imu", 1.0 + i * 0.005, "imu_link", [i, 0.0, 0.0], [0.0, 0.0, -9.8])


def test_truncated_file_is_read_as_far_as_intact(tmp_path):
    path = tmp_path / "full.mcap"
    _chunked_log(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.warns(LogWarning, match="no summary to use .no footer"):
        reader = LogReader(cut)
    with pytest.warns(LogWarning, match=r"truncated or damaged at byte") as record:
        events = list(reader)
    final = [str(w.message) for w in record if "stopped before the end" in str(w.message)]
    assert final and f"{len(events)} messages" in final[0] and "/imu up to t = " in final[0]
    assert not reader.report.complete
    assert 0.4 * 2000 < len(events) < 0.8 * 2000
    np.testing.assert_array_equal([e.gyro[0] for e in events], np.arange(len(events)))


def test_file_without_summary(tmp_path):
    """Data section intact, summary and footer gone: everything is read, with a warning."""
    from mcap.records import DataEnd
    from mcap.stream_reader import StreamReader

    path = tmp_path / "full.mcap"
    _chunked_log(path, 500)
    with path.open("rb") as fh:
        reader = StreamReader(fh, emit_chunks=True)
        for rec in reader.records:
            if isinstance(rec, DataEnd):
                end = fh.tell()
                break
    nosum = tmp_path / "nosummary.mcap"
    nosum.write_bytes(path.read_bytes()[:end])
    with pytest.warns(LogWarning, match=r"no summary to use .no footer.*a scan of the file "
                      r"\(the file ends right after its data section"):
        summary = inspect_log(nosum)
    assert summary.has_summary is False and summary.topics[0].count == 500
    with pytest.warns(LogWarning, match="no summary to use"):
        reader = LogReader(nosum)
    with pytest.warns(LogWarning, match="every message was read") as record:
        events = list(reader)
    # DataEnd proves the data section complete: nothing is lost and nothing says so
    assert len(events) == 500 and reader.report.complete
    assert not any("lost" in str(w.message) or "stopped" in str(w.message) for w in record)


def test_a_log_without_a_summary_is_scanned_once_to_load_it(tmp_path, monkeypatch):
    """load_log chooses its truth topic from the log's summary and reads the log with it: one
    inspection (a scan of the whole file where the summary is gone), with its one warning. A
    LogReader refuses an inspection of another log's files."""
    from data import mcap_reader
    from tools.logdata import load_log

    path = tmp_path / "full.mcap"
    _chunked_log(path, 500)
    nosum = tmp_path / "nosummary.mcap"
    nosum.write_bytes(path.read_bytes()[:-4096])
    scans = []
    inspect = mcap_reader._inspect
    monkeypatch.setattr(mcap_reader, "_inspect", lambda *a: scans.append(a) or inspect(*a))
    with pytest.warns(LogWarning, match="no summary to use") as record:
        log = load_log(nosum)
    assert len(scans) == 1 and len(log.imu.t) > 0
    assert sum("no summary to use" in str(w.message) for w in record) == 1
    with pytest.warns(LogWarning, match="no summary to use"):
        other = mcap_reader.inspect_files(nosum)
    with pytest.raises(ValueError, match="not of"):
        LogReader(path, inspection=other)


def test_corrupt_chunk_is_skipped_with_a_warning(tmp_path):
    path = tmp_path / "full.mcap"
    _chunked_log(path)
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside a compressed chunk of the data section
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    reader = LogReader(bad)
    with pytest.warns(LogWarning, match="chunk"):
        events = list(reader)
    assert 1500 < len(events) < 2000
    gyro = np.array([e.gyro[0] for e in events])
    assert np.all(np.diff(gyro) > 0)  # what is delivered is intact and in order


def test_undecodable_schema_skips_the_channel(tmp_path):
    path = tmp_path / "badschema.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start("ros2", "test")
        good = w.register_schema("sensor_msgs/msg/Imu", "ros2msg",
                                 msgdef("sensor_msgs/msg/Imu").encode())
        bad = w.register_schema("sensor_msgs/msg/CameraInfo", "ros2msg", b"%% not a message %%")
        c1 = w.register_channel("/imu", "cdr", good)
        c2 = w.register_channel("/camera_info", "cdr", bad)
        from data.mcap_writer import header, quaternion, vector3
        from data.ros_types import typestore
        msg = msg_class("sensor_msgs/msg/Imu")(
            header=header(1.0, "imu"), orientation=quaternion([0, 0, 0, 1]),
            orientation_covariance=np.zeros(9), angular_velocity=vector3([1, 2, 3]),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=vector3([0, 0, 1]),
            linear_acceleration_covariance=np.zeros(9))
        w.add_message(c1, 1, bytes(typestore().serialize_cdr(msg, "sensor_msgs/msg/Imu")), 1)
        w.add_message(c2, 1, b"\x00\x01\x00\x00garbage", 1)
        w.finish()
    reader = LogReader(path, required=("imu", "camera_info"))
    with pytest.warns(LogWarning, match=r"'/camera_info'.*skipped.*schema cannot be decoded"):
        events = list(reader)
    assert len(events) == 1 and isinstance(events[0], ImuEvent)
    assert "/camera_info" in reader.report.skipped_channels


def test_not_an_mcap_file(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(LogFormatError, match="not an MCAP file"):
        list(LogReader(path))
    with pytest.raises(LogFormatError, match="no such file"):
        LogReader(tmp_path / "missing.mcap")


def test_writes_are_atomic(tmp_path):
    path = tmp_path / "out.mcap"
    with pytest.raises(RuntimeError), LogWriter(path) as log:
        log.imu("/imu", 1.0, "imu_link", [0, 0, 0], [0, 0, 0])
        raise RuntimeError("crash mid-write")
    assert not path.exists() and not list(tmp_path.iterdir())
    _imu_log(path, [1.0, 2.0])
    before = path.read_bytes()
    with pytest.raises(LogError), LogWriter(path) as log:
        log.imu("/imu", -1.0, "imu_link", [0, 0, 0], [0, 0, 0])  # negative stamp: refused
    assert path.read_bytes() == before  # the previous complete file is untouched


def test_message_fields_cannot_be_misspelled_or_missing():
    Vector3 = msg_class("geometry_msgs/msg/Vector3")
    with pytest.raises(TypeError):
        Vector3(x=1.0, y=2.0, zz=3.0)
    with pytest.raises(TypeError):
        Vector3(x=1.0, y=2.0)


def test_tum_and_csv_exports(tmp_path):
    from data.export import read_tum, write_csv, write_tum

    t = np.array([1.0, 2.0])
    p = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    q = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.6, 0.8]])
    write_tum(tmp_path / "t.tum", t, p, q)
    t2, p2, q2 = read_tum(tmp_path / "t.tum")
    np.testing.assert_allclose(t2, t)
    np.testing.assert_allclose(p2, p)
    np.testing.assert_allclose(q2, q)
    with pytest.raises(LogError, match="NaN"):
        write_tum(tmp_path / "n.tum", t, p * np.nan, q)
    assert not (tmp_path / "n.tum").exists()
    write_csv(tmp_path / "x.csv", ["a", "b"], [[1, 2], [3, 4]])
    assert (tmp_path / "x.csv").read_text().splitlines()[0] == "a,b"


def test_memory_does_not_grow_with_log_length(tmp_path):
    """Peak RSS of reading 300 raw 720p frames (~280 MB) stays far below the log size."""
    path = tmp_path / "big.mcap"
    frame = np.random.default_rng(0).integers(0, 255, (720, 1280), dtype=np.uint8)
    with LogWriter(path, compression="none") as log:
        for i in range(300):
            log.raw_image("/cam", 1.0 + i * 0.05, "cam", frame)
            log.imu("/imu", 1.0 + i * 0.05, "imu_link", [0, 0, 0], [0, 0, -9.8])
    code = ("import resource, sys\n"
            "from data.mcap_reader import LogReader\n"
            "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            "n = sum(e.gray().shape[0] > 0 for e in LogReader(sys.argv[1], required=('image',))"
            " if hasattr(e, 'gray'))\n"
            "peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            "print(n, (peak - base) / 1024)\n")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True,
                         check=True).stdout.split()
    assert int(out[0]) == 300
    assert float(out[1]) < 120.0  # MB above the interpreter's own peak, for a ~280 MB log


def test_fast_and_rosbags_decoders_agree(sim_log):
    """mcap-ros2-support-fast (the reader's) against rosbags, on every ROS type in our logs."""
    from mcap.reader import make_reader

    from data.decoders import FastRos2DecoderFactory, Ros2DecoderFactory

    fast, slow = FastRos2DecoderFactory(), Ros2DecoderFactory()
    seen = set()
    with sim_log.open("rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            if schema.name in seen or channel.message_encoding != "cdr":
                continue  # the truth corners are Foxglove protobuf
            seen.add(schema.name)
            a = fast.decoder_for(channel.message_encoding, schema)(message.data)
            b = slow.decoder_for(channel.message_encoding, schema)(message.data)
            if hasattr(b, "header"):
                assert (a.header.stamp.sec, a.header.stamp.nanosec, a.header.frame_id) == (
                    b.header.stamp.sec, b.header.stamp.nanosec, b.header.frame_id)
            if schema.name == "sensor_msgs/msg/Imu":
                assert a.angular_velocity.x == b.angular_velocity.x
            if schema.name == "sensor_msgs/msg/Image":
                assert bytes(a.data) == bytes(b.data)
            if schema.name == "runway_nav/msg/RunwayLines":
                np.testing.assert_array_equal(a.left.covariance, b.left.covariance)
    assert {"sensor_msgs/msg/Imu", "sensor_msgs/msg/Image", "runway_nav/msg/RunwayLines",
            "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage"} <= seen


def test_camera_imu_extrinsics_from_tf_static(short_sim, sim_log):
    """The tree recovers the simulator's mounting (body FRD to camera) from /tf_static."""
    from data.events import TransformEvent
    from data.transforms import TransformTree

    _, events = _events(sim_log)
    tree = TransformTree(e for e in events if isinstance(e, TransformEvent))
    R, t = tree.lookup("imu_link", "camera_optical")  # camera in the IMU (body) frame
    np.testing.assert_allclose(t, short_sim.lever_arm_b, atol=1e-12)
    np.testing.assert_allclose(R.as_matrix(), short_sim.R_cb.T, atol=1e-12)
    with pytest.raises(LogError, match="no transform mentions frame 'lidar'"):
        tree.lookup("lidar", "imu_link")


@pytest.mark.parametrize("encoding", ["mono16", "rgb8", "bgr8"])
def test_raw_image_encodings(tmp_path, encoding):
    import cv2

    rng = np.random.default_rng(5)
    if encoding == "mono16":
        img = rng.integers(0, 65535, (30, 40), dtype=np.uint16)
        expected = img
    else:
        img = rng.integers(0, 255, (30, 40, 3), dtype=np.uint8)
        code = cv2.COLOR_RGB2GRAY if encoding == "rgb8" else cv2.COLOR_BGR2GRAY
        expected = cv2.cvtColor(img, code)
    path = tmp_path / f"{encoding}.mcap"
    with LogWriter(path) as log:
        log.raw_image("/cam", 1.0, "cam", img, encoding)
    _, events = _events(path, required=("image",))
    np.testing.assert_array_equal(events[0].gray(), expected)


def test_rational_polynomial_calibration_gives_the_camera(tmp_path):
    from vision.camera import Camera

    K = np.array([[900.0, 0, 640], [0, 905.0, 360], [0, 0, 1]])
    D = [-0.3, 0.1, 1e-4, -2e-4, 0.01, 0.02, -0.01, 0.005]
    path = tmp_path / "cal.mcap"
    with LogWriter(path) as log:
        log.camera_info("/cam/info", 1.0, "cam", K, D, 1280, 720)
    _, events = _events(path, required=("camera_info",))
    info = events[0]
    assert info.distortion_model == "rational_polynomial"
    cam = Camera.from_calibration(info.K, info.width, info.height, info.D, info.distortion_model)
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.dist, D)


def test_imu_orientation_with_covariance_round_trips(tmp_path):
    """An INS/AHRS attitude in sensor_msgs/Imu reaches ImuEvent; without one (REP-145's -1) the
    event says None."""
    from data.events import ImuEvent
    from data.mcap_reader import LogReader
    from data.mcap_writer import LogWriter

    path = tmp_path / "att.mcap"
    q = np.array([0.1, -0.2, 0.3, 0.9])
    q = q / np.linalg.norm(q)
    cov = np.diag([1e-6, 2e-6, 3e-6])
    with LogWriter(path) as log:
        log.imu("/ins", 1.0, "imu_link", [0, 0, 0], [0, 0, -9.8], orientation=q, orientation_cov=cov)
        log.imu("/ins", 1.005, "imu_link", [0, 0, 0], [0, 0, -9.8])
    events = [e for e in LogReader(path, required=()) if isinstance(e, ImuEvent)]
    np.testing.assert_allclose(events[0].orientation, q)
    np.testing.assert_allclose(events[0].orientation_cov, cov)
    assert events[1].orientation is None and events[1].orientation_cov is None


def test_an_ambiguous_kind_that_is_not_required_is_reported(tmp_path):
    """Two image topics and none chosen: no images, and a warning that says why and how."""
    path = tmp_path / "two_cameras.mcap"
    img = np.zeros((4, 6), np.uint8)
    with LogWriter(path) as log:
        for i in range(3):
            log.imu("/imu", 1.0 + i * 0.01, "imu_link", [0.0, 0.0, 0.0], [0.0, 0.0, -9.8])
        log.raw_image("/cam/left", 1.0, "left", img)
        log.raw_image("/cam/right", 1.0, "right", img)
    with pytest.warns(LogWarning, match=r"several image topics \(/cam/left, /cam/right\)"):
        reader = LogReader(path)
    assert not any(isinstance(e, ImageEvent) for e in reader)
    assert "image" not in reader.selection
    chosen = LogReader(path, topics={"image": "/cam/right"})
    assert sum(isinstance(e, ImageEvent) for e in chosen) == 1 and not chosen.report.warnings


@pytest.mark.parametrize("K", [np.zeros((3, 3)), np.diag([np.nan, 500.0, 1.0])])
def test_an_unusable_camera_calibration_is_dropped_with_the_topic_named(tmp_path, K):
    path = tmp_path / "bad_info.mcap"
    with LogWriter(path) as log:
        log.imu("/imu", 1.0, "imu_link", [0.0, 0.0, 0.0], [0.0, 0.0, -9.8])
        log.camera_info("/cam/info", 1.0, "cam", K, [], 640, 480)
    unusable = r"/cam/info: calibration .* unusable \((K has no positive focal|K or D holds NaN)"
    with pytest.warns(LogWarning, match=unusable):
        reader = LogReader(path)
        events = list(reader)
    assert not any(isinstance(e, CameraInfoEvent) for e in events)
    assert reader.report.streams["/cam/info"].decode_errors == 1
